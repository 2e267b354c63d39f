"""10-beam horizontal laser scan (the Laser-only baseline of Tai et al. [8]).

The beams lie in the ``lidar`` site's horizontal plane (the chassis x-y plane, so they tilt
with the vehicle, as a body-mounted 2-D lidar does), at angles
``linspace(-fov/2, +fov/2, n_beams)`` about the site's +z from its +x (forward) axis: beam 0
points to the right (-y), the last beam to the left (+y). Each reading is the ray distance to
the first terrain or obstacle surface, clipped to ``max_range`` (no hit reads max_range).
Terrain hits are exact (`geometry.exact_terrain_ray`); the scan is a few thousand gathers.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from terranav_jax.env.sensors.geometry import exact_terrain_ray, obstacle_hit_prepared, prepare_obstacles


@dataclasses.dataclass(frozen=True)
class LaserConfig:
    n_beams: int = 10
    fov_deg: float = 180.0
    max_range: float = 10.0
    obstacle_kinds: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.obstacle_kinds is not None:
            object.__setattr__(self, "obstacle_kinds", tuple(int(k) for k in self.obstacle_kinds))


def beam_dirs(cfg: LaserConfig) -> np.ndarray:
    """(n_beams, 3) unit beam directions in the site (= chassis) frame."""
    a = np.deg2rad(np.linspace(-cfg.fov_deg / 2, cfg.fov_deg / 2, cfg.n_beams)) if cfg.n_beams > 1 else np.zeros(1)
    return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1).astype(np.float32)


def laser_scan(cfg: LaserConfig, hf, obstacles, site_pos, site_xmat):
    """(n_beams,) float32 ranges in metres from the lidar site pose (pos (3,), xmat (3, 3))."""
    R = jnp.asarray(site_xmat, jnp.float32).reshape(3, 3)
    o = jnp.asarray(site_pos, jnp.float32)
    B = beam_dirs(cfg)
    dx = R[0, 0] * B[:, 0] + R[0, 1] * B[:, 1] + R[0, 2] * B[:, 2]
    dy = R[1, 0] * B[:, 0] + R[1, 1] * B[:, 1] + R[1, 2] * B[:, 2]
    dz = R[2, 0] * B[:, 0] + R[2, 1] * B[:, 1] + R[2, 2] * B[:, 2]
    lam = exact_terrain_ray(hf, o[0], o[1], o[2], dx, dy, dz, cfg.max_range)
    if obstacles is not None:
        P = prepare_obstacles(obstacles, o, cfg.obstacle_kinds)
        lam = jnp.minimum(lam, obstacle_hit_prepared(P, dx, dy, dz, cfg.obstacle_kinds))
    return jnp.minimum(lam, cfg.max_range).astype(jnp.float32)
