"""In-graph sensors: depth camera, local point cloud, laser scan and shaded RGB image.

All functions take ONE world (`HeightField`, `Obstacles`) and a pose, are pure, jittable and
vmappable (the heavy ones batch themselves in cache-sized chunks under vmap), and return
float32. `sense` is the per-step entry point; see each module's docstring for conventions.
"""

import jax
import numpy as np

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


def make_sense_fn(cfg: SensorConfig, slots=None):
    """The env's per-step hook: (world, chassis_pos, chassis_xmat, key) -> `sense` dict.
    ``slots``: the obstacle slots that can hold a solid (`scenario.solid_slots`; None: all of
    them). The others are inactive in every world, so the hook senses without them: the same
    readings without their per-pixel and per-point work; with no slot at all it senses no
    obstacles."""
    if slots is None:
        return lambda world, pos, rot, key: sense(cfg, world.hf, world.obstacles, pos, rot, key)
    if len(slots) == 0:
        return lambda world, pos, rot, key: sense(cfg, world.hf, None, pos, rot, key)
    idx = np.asarray(slots, np.int32)
    cut = cfg.for_slots(tuple(int(i) for i in slots))

    def sense_slots(world, pos, rot, key):
        return sense(cut, world.hf, jax.tree.map(lambda a: a[idx], world.obstacles), pos, rot, key)

    return sense_slots


__all__.append("make_sense_fn")
