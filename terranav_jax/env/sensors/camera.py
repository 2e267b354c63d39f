"""Depth-camera model: configuration, pixel rays, mounting, d_obs band and noise.

Projection
----------
A pinhole camera in MuJoCo's convention: it looks along its -z axis, +y is up and +x is right.
The image has ``height`` x ``width`` pixels, row 0 at the top and column 0 at the left. The
centre ray of pixel (i, j) has camera-frame direction (normalised)::

    x_j = (2 (j + 0.5) / W - 1) * tan(fovx / 2)
    y_i = (1 - 2 (i + 0.5) / H) * tan(fovy / 2)
    dir = (x_j, y_i, -1) / |(x_j, y_i, -1)|

With ``fovx_deg=None`` the pixels are square (tan(fovx/2) = W/H tan(fovy/2)), which is exactly
MuJoCo's own projection of camera ``depth`` (fovy 60 deg in ugv.xml) rendered at W x H.

The paper (III-A-2-a) renders a wider source image, area-interpolates its full width down to
100 columns and keeps its middle 100 rows. The equivalent reading used here: columns sample
the full horizontal field of view at column centres (a depth sensor with 100 columns; the
area average of a depth image would blur depth edges into values no surface has), and rows are
the central band of the source, whose vertical field of view is ``fovy_deg``. With the default
square 100 x 100 image this is the camera's own 60 x 60 deg view. To mimic a wider source set
``fovx_deg`` to its horizontal fov and ``fovy_deg`` to 2 atan(tan(fovy_src / 2) 100 / H_src).

Depth convention
----------------
**Ray distance**: the Euclidean distance in metres from the camera centre to the first surface
along the pixel's centre ray, i.e. exactly what ``mujoco.mj_ray(m, d, cam_xpos, dir_world)``
returns for ``dir_world = cam_xmat @ dir``. Pixels that see nothing within ``max_range`` (sky,
beyond range, off the field) read ``max_range``. `z_depth` converts to planar depth.

d_obs band
----------
`obstacle_distance` is the minimum over the rows 0..`band_rows`(cfg)-1 (the top of the image
down to a little below the horizon), all columns. A row is in the band when its centre ray, in
a level camera at height ``band_cam_height`` over flat ground, would meet the ground no closer
than ``band_ground_range`` (5 m, where the paper's r_obs starts to act): the row's elevation
is above -asin(band_cam_height / band_ground_range). The centre column is the steepest ray of
a row, so every pixel of the band then reads >= 5 m on flat ground. ``band_cam_height`` is the
LOWEST plausible camera height (a lower camera sees the ground farther away); the nominal height
is 0.23 m chassis + 0.1 m mount = 0.33 m, 0.30 m leaves room for tyre sag. For the default
camera the band is rows 0..54 (55 rows).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

# Mounting offsets in the chassis frame; they match ugv.xml.
CAMERA_POS = (0.42, 0.0, 0.1)
# camera axes in the chassis frame (xyaxes "0 -1 0 0 0 1"): columns are camera x, y, z
CAMERA_ROT = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
LIDAR_POS = (0.3, 0.0, 0.15)

METHODS = ("columns", "reference", "exact", "plane")


@dataclasses.dataclass(frozen=True)
class DepthConfig:
    """Depth camera settings. Frozen and hashable: pass it as a static argument.

    method:
      * ``"columns"`` (default, fast): exact surface profiles on ``n_columns`` vertical
        azimuth planes through the camera, a per-pixel binary search on their running maximum of
        elevation, then ``newton_steps`` exact triangle-plane corrections on the pixel's own ray
        (see `depth.py`). The trade-off (share of pixels within max(2 cm, 1%) of mj_ray,
        6 random worlds, roll/pitch <= 20 deg; images/s at N = 256 on this 2-core machine,
        same run): width planes + 1 Newton step (default) 99.81%, ~1200/s; 2 x width planes
        99.90%, ~1100/s; 0 Newton steps 99.39%, ~1650/s; the reference march 99.75%,
        ~210/s. A level camera with ``n_columns == width`` is exact.
      * ``"reference"``: the per-pixel march (64 uniform steps, 5 bisections).
      * ``"exact"``: the per-pixel breakpoint walk (exact, slow; a test oracle).
      * ``"plane"``: one ray-plane division per pixel; exact, and valid only on a flat field
        (every vertex at one height). `UGVEnv` switches its cameras to it on scenarios
        without relief (`scenario.has_flat_terrain`: stages 1 and 2).
    """

    height: int = 100
    width: int = 100
    fovy_deg: float = 60.0
    fovx_deg: float | None = None
    max_range: float = 10.0
    method: str = "columns"
    n_columns: int = 0  # 0: width (exact image columns for a level camera)
    newton_steps: int = 1
    env_chunk: int = 256  # at most this many envs per lax.map chunk under vmap on CPU (GPU: the whole batch)
    obstacle_kinds: tuple[int, ...] | None = None  # static slot kinds, e.g. ModelSpec().obstacle_kinds
    ref_steps: int = 64
    ref_bisections: int = 5
    band_ground_range: float = 5.0
    band_cam_height: float = 0.30
    noise_std: float = 0.0  # relative Gaussian noise: d * (1 + noise_std * N(0, 1))
    noise_dropout: float = 0.0  # probability a pixel reads max_range
    rows: int = 0  # render only the top `rows` rows of the height x width image (0: all of them)

    def __post_init__(self):
        if self.obstacle_kinds is not None:
            object.__setattr__(self, "obstacle_kinds", tuple(int(k) for k in self.obstacle_kinds))
        if self.method not in METHODS:
            raise ValueError(f"DepthConfig.method must be one of {METHODS}, got {self.method!r}")
        if self.height < 1 or self.width < 1:
            raise ValueError("DepthConfig.height and width must be positive")
        if not 0 <= self.rows <= self.height:
            raise ValueError(f"DepthConfig.rows must be in [0, height = {self.height}], got {self.rows}")

    @property
    def rendered_rows(self) -> int:
        return self.rows if self.rows > 0 else self.height

    @property
    def columns(self) -> int:
        return self.n_columns if self.n_columns > 0 else self.width

    @property
    def tan_half(self) -> tuple[float, float]:
        ty = math.tan(math.radians(self.fovy_deg) / 2)
        tx = math.tan(math.radians(self.fovx_deg) / 2) if self.fovx_deg else ty * self.width / self.height
        return tx, ty


@functools.lru_cache(maxsize=32)
def _pixel_rays_np(cfg: DepthConfig) -> np.ndarray:
    tx, ty = cfg.tan_half
    j = np.arange(cfg.width, dtype=np.float64)
    i = np.arange(cfg.rendered_rows, dtype=np.float64)
    x = (2 * (j + 0.5) / cfg.width - 1) * tx
    y = (1 - 2 * (i + 0.5) / cfg.height) * ty
    X, Y = np.meshgrid(x, y)
    d = np.stack([X, Y, -np.ones_like(X)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d = d.astype(np.float32)
    d.setflags(write=False)
    return d


def pixel_rays(cfg: DepthConfig) -> np.ndarray:
    """(rows, W, 3) float32 unit centre-ray directions in the camera frame (see module doc); rows
    is H unless the config renders only its top ``rows``."""
    return _pixel_rays_np(cfg)


def band_rows(cfg: DepthConfig) -> int:
    """Number of top rows that make up the d_obs band (see module doc)."""
    _, ty = cfg.tan_half
    h, r = cfg.band_cam_height, cfg.band_ground_range
    y_min = -h / math.sqrt(max(r * r - h * h, 1e-12))  # tan of the lowest allowed elevation
    i = np.arange(cfg.height)
    y = (1 - 2 * (i + 0.5) / cfg.height) * ty
    return int(np.sum(y >= y_min - 1e-12))


def obstacle_distance(depth, cfg: DepthConfig):
    """d_obs: minimum depth over the band rows (all columns). Works on (..., rows, W) with at
    least `band_rows`(cfg) rows."""
    n = band_rows(cfg)
    return jnp.min(depth[..., :n, :], axis=(-2, -1))


def z_depth(depth, cfg: DepthConfig):
    """Ray distance -> planar depth along the optical axis (..., H, W)."""
    return depth * (-jnp.asarray(pixel_rays(cfg)[..., 2]))


def world_rays(cfg: DepthConfig, cam_xmat):
    """World directions (dx, dy, dz), each (H, W), of the pixel rays for rotation cam_xmat."""
    D = pixel_rays(cfg)
    R = jnp.asarray(cam_xmat, jnp.float32).reshape(3, 3)
    Dx, Dy, Dz = (jnp.asarray(D[..., k]) for k in range(3))
    dx = R[0, 0] * Dx + R[0, 1] * Dy + R[0, 2] * Dz
    dy = R[1, 0] * Dx + R[1, 1] * Dy + R[1, 2] * Dz
    dz = R[2, 0] * Dx + R[2, 1] * Dy + R[2, 2] * Dz
    return dx, dy, dz


def _mat(x):
    return jnp.asarray(x, jnp.float32).reshape(3, 3)


def _apply(R, v):
    return jnp.stack([R[k, 0] * v[0] + R[k, 1] * v[1] + R[k, 2] * v[2] for k in range(3)])


def mount_pose(chassis_pos, chassis_xmat, offset, rot=None):
    """World pose of a frame fixed at ``offset`` (and rotation ``rot``) in the chassis frame."""
    R = _mat(chassis_xmat)
    pos = jnp.asarray(chassis_pos, jnp.float32) + _apply(R, offset)
    if rot is None:
        return pos, R
    Rl = np.asarray(rot, np.float32)
    Rw = jnp.stack(
        [jnp.stack([R[i, 0] * Rl[0, j] + R[i, 1] * Rl[1, j] + R[i, 2] * Rl[2, j] for j in range(3)]) for i in range(3)]
    )
    return pos, Rw


def camera_pose(chassis_pos, chassis_xmat):
    """(cam_pos (3,), cam_xmat (3, 3)): equals MuJoCo's d.cam_xpos / d.cam_xmat of ``depth``."""
    return mount_pose(chassis_pos, chassis_xmat, CAMERA_POS, CAMERA_ROT)


def lidar_pose(chassis_pos, chassis_xmat):
    """(site_pos (3,), site_xmat (3, 3)) of the ``lidar`` site (axes = chassis axes)."""
    return mount_pose(chassis_pos, chassis_xmat, LIDAR_POS)


def add_noise(depth, cfg: DepthConfig, key):
    """Optional noise model (off by default): relative Gaussian + dropout to max_range."""
    if key is None or (cfg.noise_std <= 0 and cfg.noise_dropout <= 0):
        return depth
    k1, k2 = jax.random.split(key)
    out = depth
    if cfg.noise_std > 0:
        out = out * (1.0 + cfg.noise_std * jax.random.normal(k1, depth.shape, depth.dtype))
    if cfg.noise_dropout > 0:
        out = jnp.where(jax.random.uniform(k2, depth.shape) < cfg.noise_dropout, cfg.max_range, out)
    return jnp.clip(out, 0.0, cfg.max_range)
