"""The multi-modal dueling Q-network (Fig. 3, III-B, III-C) and its observation contract.

Observation dict, any leading batch dims `...` (only the keys of the model's modalities):
  pose   (..., 4, 4)     frames t-9, t-6, t-3, t (newest LAST), features [d, theta, v, w]
  depth  (..., 4, H, W)  metres, same frame order                      ('image')
  points (..., N, 3)     vehicle frame, current frame                  ('point')
  laser  (..., beams)    metres, current frame                         ('laser')
  rgb    (..., H, W, 3)  in [0, 1], current frame                      ('rgb')

Forward pass: per frame, Omega_i = (image features M_i, pose features P_i) (eq. 17); the
LSTM runs over Omega_1..Omega_4 earliest to latest from a zero state (eq. 18, Table III),
or, without the LSTM, an MLP reads the newest frame only. Current-frame features (point,
laser, rgb) are concatenated after it, and the dueling head gives
Q = V + A - mean(A) (eq. 3).

Top-level parameter modules: 'pose', 'image', 'point', 'laser', 'rgb' (encoders, only
those of the modalities) and 'policy' (LSTM or MLP trunk + value / advantage streams).
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from terranav_jax.nets.baselines import ResNetEncoder, VGG16Encoder
from terranav_jax.nets.config import NetConfig
from terranav_jax.nets.encoders import DifeNetCNN, LaserEncoder, PointNetEncoder, PoseEncoder, leaky_relu

OBS_KEY = {"pose": "pose", "image": "depth", "point": "points", "laser": "laser", "rgb": "rgb"}


def observation_shapes(cfg: NetConfig) -> dict[str, tuple[int, ...]]:
    """Per-observation shapes (no batch dims) of the keys this network reads."""
    height, width = cfg.image_size
    shapes = {
        "pose": (cfg.num_frames, cfg.pose_dim),
        "depth": (cfg.num_frames, height, width),
        "points": (cfg.num_points, 3),
        "laser": (cfg.num_beams,),
        "rgb": (height, width, 3),
    }
    return {OBS_KEY[m]: shapes[OBS_KEY[m]] for m in cfg.modalities}


def dummy_observation(cfg: NetConfig, batch_shape: tuple[int, ...] = (1,)) -> dict[str, jnp.ndarray]:
    """Zeros with the right keys, shapes and dtype (float32), e.g. for `init`."""
    return {k: jnp.zeros(batch_shape + s, jnp.float32) for k, s in observation_shapes(cfg).items()}


def image_encoder(cfg: NetConfig, name: str, rgb: bool = False) -> nn.Module:
    """The 'image' module cfg.image_encoder names; 'rgb' always uses the DifeNet CNN."""
    kind = "difenet" if rgb else cfg.image_encoder
    if kind == "difenet":
        return DifeNetCNN(
            channels=cfg.conv_channels,
            strides=cfg.conv_strides,
            kernel=cfg.conv_kernel,
            padding=cfg.conv_padding,
            conv_activation=cfg.conv_activation,
            pool_size=cfg.pool_size,
            fc=cfg.image_fc,
            features=cfg.image_features,
            name=name,
        )
    first = dict(first_features=cfg.conv_channels[0], first_stride=cfg.conv_strides[0], width=cfg.baseline_width)
    if kind == "vgg16":
        return VGG16Encoder(**first, pool_size=cfg.pool_size, fc=cfg.image_fc, features=cfg.image_features, name=name)
    return ResNetEncoder(depth=kind, **first, features=cfg.image_features, name=name)


class DuelingPolicy(nn.Module):
    """The 'policy' module: LSTM (or MLP) over the frame features, then V and A streams."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, frames, current):
        """frames (B, T, F) earliest -> latest; current (B, E) features of the newest frame."""
        cfg = self.cfg

        def hidden(x, features, name):  # Dense (+ LayerNorm when cfg.layer_norm) + LeakyReLU
            x = nn.Dense(features, name=name)(x)
            return leaky_relu(nn.LayerNorm(name=f"{name}_norm")(x) if cfg.layer_norm else x)

        self.sow("intermediates", "frame_features", frames)
        if cfg.use_lstm:
            cell = nn.OptimizedLSTMCell(cfg.lstm_hidden, name="lstm")
            zeros = jnp.zeros(frames.shape[:1] + (cfg.lstm_hidden,), frames.dtype)
            carry = (zeros, zeros)  # (c, h): zero initial state at every forward (Table III)
            for t in range(frames.shape[1]):  # unrolled: T = 4 is static and small
                carry, trunk = cell(carry, frames[:, t])
        else:
            trunk = hidden(frames[:, -1], cfg.lstm_hidden, "trunk")
        self.sow("intermediates", "trunk", trunk)
        x = jnp.concatenate([trunk, current], axis=-1)  # point features join AFTER the LSTM
        value = nn.Dense(1, name="value")(hidden(x, cfg.head_hidden, "value_hidden"))
        advantage = nn.Dense(cfg.num_actions, name="advantage")(hidden(x, cfg.head_hidden, "advantage_hidden"))
        self.sow("intermediates", "state_value", value)
        self.sow("intermediates", "advantages", advantage)
        return value + advantage - advantage.mean(axis=-1, keepdims=True)  # eq. (3)


STACKED = ("pose", "image")  # modules read once per frame (t-9, t-6, t-3, t); the others read the current frame


def feature_shapes(cfg: NetConfig) -> dict[str, tuple[int, ...]]:
    """Per-observation shapes of each module's features: (frames, F) for the stacked modules
    (pose, image), (F,) for the current-frame ones (point, laser, rgb)."""
    sizes = {"pose": cfg.pose_hidden[-1], "image": cfg.image_features, "point": cfg.point_channels[-1],
             "laser": cfg.laser_hidden[-1], "rgb": cfg.image_features}
    return {m: ((cfg.num_frames, sizes[m]) if m in STACKED else (sizes[m],)) for m in cfg.modalities}


class QNetwork(nn.Module):
    """obs dict -> Q (..., num_actions) float32. Modules exist only for cfg.modalities.

    Two halves that the trainer also calls apart (`method=`): `encode(module, x)`, one
    module's features of its raw input (per frame for pose and image, any leading dims), and
    `head(features)`, Q from a dict of every module's features (`feature_shapes`). A frozen
    encoder's features can so be computed once per frame and reused (train/dqn.py).
    """

    cfg: NetConfig

    def setup(self):
        cfg = self.cfg
        self.pose = PoseEncoder(cfg.pose_hidden)
        if "image" in cfg.modalities:
            self.image = image_encoder(cfg, "image")
        if "point" in cfg.modalities:
            self.point = PointNetEncoder(cfg.tnet_channels, cfg.tnet_fc, cfg.point_channels)
        if "laser" in cfg.modalities:
            self.laser = LaserEncoder(cfg.laser_hidden)
        if "rgb" in cfg.modalities:
            self.rgb = image_encoder(cfg, "rgb", rgb=True)
        self.policy = DuelingPolicy(cfg)

    def encode(self, module: str, x) -> jnp.ndarray:
        """Features (..., F) of one module's raw input (..., *shape): pose (..., 4), image
        (..., H, W) depth in metres, point (..., N, 3), laser (..., beams), rgb (..., H, W, 3)."""
        cfg = self.cfg
        x = jnp.asarray(x, jnp.float32)
        rank = {"pose": 1, "image": 2, "point": 2, "laser": 1, "rgb": 3}[module]
        lead, shape = x.shape[: x.ndim - rank], x.shape[x.ndim - rank:]
        flat = x.reshape((-1,) + shape)
        if module == "pose":
            out = self.pose(flat)
        elif module == "image":
            out = self.image((flat / cfg.depth_scale)[..., None])
        elif module == "point":
            out = self.point(flat)
        elif module == "laser":
            out = self.laser(flat / cfg.depth_scale)
        else:
            out = self.rgb(flat)
        return out.reshape(lead + out.shape[-1:])

    def head(self, features: dict) -> jnp.ndarray:
        """Q (B, num_actions) from every module's features: stacked ones (B, T, F) with the
        newest frame last (the last `frames_used` are read), current ones (B, F)."""
        cfg = self.cfg
        per_frame = [features[m][:, -cfg.frames_used:] for m in ("image", "pose") if m in cfg.modalities]
        frames = jnp.concatenate(per_frame, axis=-1)  # Omega_i = (M_i, P_i), eq. (17)
        current = [features[m] for m in ("point", "laser", "rgb") if m in cfg.modalities]
        current = jnp.concatenate(current, axis=-1) if current else jnp.zeros(frames.shape[:1] + (0,), frames.dtype)
        return self.policy(frames, current)

    def __call__(self, obs: dict) -> jnp.ndarray:
        cfg = self.cfg
        shapes = observation_shapes(cfg)
        missing = sorted(set(shapes) - set(obs))
        if missing:
            raise KeyError(f"observation lacks {missing} needed by modalities {cfg.modalities}")
        batch_shape = jnp.shape(obs["pose"])[:-2]
        for key, shape in shapes.items():
            if tuple(jnp.shape(obs[key])) != batch_shape + shape:
                raise ValueError(f"obs[{key!r}] has shape {jnp.shape(obs[key])}, expected {batch_shape} + {shape}")
        # flatten the leading dims; extra keys (another model's modalities) are ignored
        flat = {k: jnp.asarray(obs[k], jnp.float32).reshape((-1,) + s) for k, s in shapes.items()}
        features = {}
        for m in cfg.modalities:
            x = flat[OBS_KEY[m]]
            features[m] = self.encode(m, x[:, -cfg.frames_used:] if m in STACKED else x)
        q = self.head(features)
        return q.reshape(batch_shape + (cfg.num_actions,))


def _init(cfg: NetConfig, rng: jax.Array) -> dict:
    return QNetwork(cfg).init(rng, dummy_observation(cfg))["params"]


# Initialisation runs once, but XLA compiles a separate RNG + initializer kernel for every
# parameter leaf: at the default optimisation level that costs ~13x the forward's compile
# on CPU (17 s for the cpu preset). -O0 cuts it ~3.5x and the run stays well under 1 s.
_init_jit = jax.jit(_init, static_argnums=0, compiler_options={"xla_backend_optimization_level": 0})


def init_params(cfg: NetConfig, rng: jax.Array) -> dict:
    """Fresh parameters: {'pose': ..., ..., 'policy': ...} (the 'params' collection)."""
    return _init_jit(cfg, rng)


def param_shapes(cfg: NetConfig) -> dict:
    """Parameter ShapeDtypeStructs without allocating (cheap even for the paper preset)."""
    return jax.eval_shape(functools.partial(_init, cfg), jax.random.key(0))


@functools.partial(jax.jit, static_argnums=0)
def q_values(cfg: NetConfig, params: dict, obs: dict) -> jnp.ndarray:
    """jit-ed `QNetwork(cfg).apply`; cfg is static (hashable), so equal configs share it."""
    return QNetwork(cfg).apply({"params": params}, obs)
