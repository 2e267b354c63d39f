"""In-graph sensors: depth camera, local point cloud, laser scan and shaded RGB image.

All functions take ONE world (`HeightField`, `Obstacles`) and a pose, are pure, jittable and
vmappable (the heavy ones batch themselves in cache-sized chunks under vmap), and return
float32. `sense` is the per-step entry point; see each module's docstring for conventions.
"""

from terranav_jax.env.sensors.camera import (
    CAMERA_POS,
    CAMERA_ROT,
    LIDAR_POS,
    DepthConfig,
    band_rows,
    camera_pose,
    lidar_pose,
    obstacle_distance,
    pixel_rays,
    world_rays,
    z_depth,
)
from terranav_jax.env.sensors.depth import render_depth, render_depth_batched
from terranav_jax.env.sensors.laser import LaserConfig, beam_dirs, laser_scan
from terranav_jax.env.sensors.points import WHEEL_PLANE_Z, PointConfig, local_points
from terranav_jax.env.sensors.sense import MODALITIES, SensorConfig, sense
from terranav_jax.env.sensors.shading import render_rgb

__all__ = [
    "CAMERA_POS",
    "CAMERA_ROT",
    "LIDAR_POS",
    "MODALITIES",
    "WHEEL_PLANE_Z",
    "DepthConfig",
    "LaserConfig",
    "PointConfig",
    "SensorConfig",
    "band_rows",
    "beam_dirs",
    "camera_pose",
    "laser_scan",
    "lidar_pose",
    "local_points",
    "obstacle_distance",
    "pixel_rays",
    "render_depth",
    "render_depth_batched",
    "render_rgb",
    "sense",
    "world_rays",
    "z_depth",
]


def make_sense_fn(cfg: SensorConfig, solids: bool = True):
    """The env's per-step hook: (world, chassis_pos, chassis_xmat, key) -> `sense` dict.
    ``solids=False`` (worlds whose obstacle slots are all inactive) senses without the slots:
    the same readings without the per-pixel and per-point work on inactive solids."""
    return lambda world, pos, rot, key: sense(cfg, world.hf, world.obstacles if solids else None, pos, rot, key)


__all__.append("make_sense_fn")
