"""Network configuration: one frozen, hashable dataclass plus the `paper` / `cpu` presets.

`NetConfig` is hashable so it can be a linen Module attribute and a `jax.jit` static
argument. Sequence fields are normalised to tuples and `modalities` to a canonical order,
so two configs that describe the same network compare (and hash) equal.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

MODALITIES = ("pose", "image", "point", "laser", "rgb")  # canonical order = module names
IMAGE_ENCODERS = ("difenet", "vgg16", "resnet18", "resnet50")


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Sizes of the DifeNet Q-network. Defaults are the `paper` preset (Table I, Table III)."""

    # What the network sees. 'pose' is always needed: it carries the target (d, theta).
    modalities: tuple[str, ...] = ("pose", "image", "point")
    image_encoder: str = "difenet"  # the 'image' module: DifeNet CNN or a IV-B-1 baseline
    use_lstm: bool = True  # False: "DifeNet without LSTM", newest frame only, MLP trunk
    num_frames: int = 4  # frames t-9, t-6, t-3, t in the observation (newest last)

    # Pose module (Table I): FC 64, FC 128, LeakyReLU.
    pose_dim: int = 4  # [d, theta, v, w]
    pose_hidden: tuple[int, ...] = (64, 128)

    # Image module (Table I). Table I gives no activation for the convolutions; without
    # one the conv stack would collapse to a single linear map, so we use LeakyReLU
    # (set conv_activation=False for the literal table; parameter counts are the same).
    image_size: tuple[int, int] = (100, 100)  # depth and rgb (H, W)
    conv_channels: tuple[int, ...] = (64, 128, 256)
    conv_strides: tuple[int, ...] = (2, 1, 1)
    conv_kernel: int = 3
    conv_padding: int = 1
    conv_activation: bool = True
    pool_size: int = 7  # adaptive average pool to pool_size x pool_size
    image_fc: int = 4096  # FC with LeakyReLU
    image_features: int = 512  # final linear layer
    depth_scale: float = 10.0  # metres are divided by this (depth and laser) before the nets
    baseline_width: float = 1.0  # channel multiplier of the VGG16 / ResNet baselines

    # Point module (Table I): T-Net 3x3, conv1d 64, 128, 512 (k1, ReLU), max pool.
    # T-Net sizes are not in Table I; these are PointNet's (shared MLP, max pool, FCs).
    num_points: int = 1024
    tnet_channels: tuple[int, ...] = (64, 128, 1024)
    tnet_fc: tuple[int, ...] = (512, 256)
    point_channels: tuple[int, ...] = (64, 128, 512)

    # Laser module (Laser-only baseline [8]): beams -> MLP.
    num_beams: int = 10
    laser_hidden: tuple[int, ...] = (512, 512)

    # Policy module: LSTM (Table III: 1 layer, 640 = 512 + 128) or an MLP of that width,
    # then the dueling streams. The head is not in Table I; each stream has one hidden
    # FC ("their respective fully connected layers", III-C).
    lstm_hidden: int = 640
    head_hidden: int = 512
    # LayerNorm before the activation of the policy's hidden layers (the trunk without an LSTM,
    # the value and advantage streams): what PQN (train/pqn.py) relies on in place of a target
    # network. Off in the paper's network; a policy loads only from one with the same setting.
    layer_norm: bool = False
    num_actions: Optional[int] = None  # None: the size of the lattice action space

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, list):
                object.__setattr__(self, field.name, tuple(value))
        unknown = set(self.modalities) - set(MODALITIES)
        if unknown:
            raise ValueError(f"unknown modalities {sorted(unknown)}; choose from {MODALITIES}")
        if "pose" not in self.modalities:
            raise ValueError("every network needs the 'pose' modality (it carries the target)")
        object.__setattr__(self, "modalities", tuple(m for m in MODALITIES if m in self.modalities))
        if self.image_encoder not in IMAGE_ENCODERS:
            raise ValueError(f"image_encoder {self.image_encoder!r} not in {IMAGE_ENCODERS}")
        if len(self.conv_channels) != len(self.conv_strides):
            raise ValueError("conv_channels and conv_strides must have the same length")
        for name in ("pose_hidden", "conv_channels", "conv_strides", "image_size", "tnet_channels", "tnet_fc",
                     "point_channels", "laser_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(not isinstance(v, int) or isinstance(v, bool) or v < 1 for v in sizes):
                raise ValueError(f"{name}: every size must be an integer >= 1, got {list(sizes)}")
        for name in ("num_frames", "pose_dim", "conv_kernel", "pool_size", "image_fc", "image_features", "num_points",
                     "num_beams", "lstm_hidden", "head_hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        if not isinstance(self.conv_padding, int) or self.conv_padding < 0:
            raise ValueError(f"conv_padding: must be an integer >= 0, got {self.conv_padding!r}")
        for name in ("depth_scale", "baseline_width"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if self.num_actions is None:
            from terranav_jax.actions import lattice_actions  # cached after the first call

            object.__setattr__(self, "num_actions", int(len(lattice_actions())))

    @property
    def frames_used(self) -> int:
        """Frames the network reads: all of them through the LSTM, else only the newest."""
        return self.num_frames if self.use_lstm else 1


PRESETS = {
    # Table I exactly: 100x100 depth, 1024 points, LSTM 640.
    "paper": {},
    # Same topology, ~0.005 GFLOP per observation so DQN training fits 2 CPU cores:
    # 50x50 -> 13x13 (s4) -> 7x7 (s2) -> 7x7 (s1); the 7x7 pool is then the identity.
    "cpu": dict(
        image_size=(50, 50),
        conv_channels=(8, 16, 32),
        conv_strides=(4, 2, 1),
        image_fc=64,
        image_features=64,
        pose_hidden=(32, 64),  # LSTM hidden 128 = 64 image + 64 pose, as 640 = 512 + 128
        num_points=64,
        tnet_channels=(16, 32, 64),
        tnet_fc=(32, 16),
        point_channels=(16, 32, 64),
        laser_hidden=(64, 64),
        lstm_hidden=128,
        head_hidden=64,
        baseline_width=0.125,  # VGG / ResNet widths 8 ... 64 (x4 for ResNet50 bottlenecks)
    ),
}

# The networks compared in the paper, as overrides of a preset.
VARIANTS = {
    "pose": dict(modalities=("pose",)),
    "pose_image": dict(modalities=("pose", "image")),  # = DifeNet in IV-D
    "pose_point": dict(modalities=("pose", "point")),
    "pose_image_point": dict(modalities=("pose", "image", "point")),  # the full network
    "difenet_no_lstm": dict(modalities=("pose", "image"), use_lstm=False),
    "vgg16": dict(modalities=("pose", "image"), image_encoder="vgg16"),
    "resnet18": dict(modalities=("pose", "image"), image_encoder="resnet18"),
    "resnet50": dict(modalities=("pose", "image"), image_encoder="resnet50"),
    "laser_only": dict(modalities=("pose", "laser"), use_lstm=False),
    "rgb_only": dict(modalities=("pose", "rgb"), use_lstm=False),
}


def get_preset(name: str, **overrides) -> NetConfig:
    """`paper` or `cpu`, with any NetConfig field overridden, e.g. modalities=('pose',)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return NetConfig(**{**PRESETS[name], **overrides})


def get_variant(variant: str, preset: str = "cpu", **overrides) -> NetConfig:
    """A network of `VARIANTS` (the paper's full model, ablations and baselines) at a preset."""
    if variant not in VARIANTS:
        raise KeyError(f"unknown variant {variant!r}; choose from {sorted(VARIANTS)}")
    return get_preset(preset, **{**VARIANTS[variant], **overrides})
