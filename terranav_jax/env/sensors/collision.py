"""d_obs, the one collision reading of every method: the depth camera's band (`camera.py`).

The paper ends an episode when the depth camera reads a surface closer than 0.8 m, and the
vehicle carries that camera whatever its network reads. So every env, with any modalities,
reads d_obs (the r_obs / r_col input and the collision termination) from the same camera: the
*collision camera*, 50 x 50 pixels over the 60 deg mount of `camera.CAMERA_POS` / `CAMERA_ROT`,
noise-free, of which only the band rows (`camera.band_rows`: surfaces at or beyond 5 m on
flat ground, 28 of 50 rows) are rendered.

Our reading of "any depth pixel < 0.8 m" is the band's minimum (below the band the camera sees
the ground right ahead of the nose, which is not an obstacle). Where a stage's observation
camera has the collision camera's geometry and no noise (the cpu preset's depth camera), d_obs
is read from the observation image instead of rendering the band again: the same numbers, no
extra cost. Any other observation camera (the paper preset's 100 x 100, a noisy one) and every
stage without a depth camera render the collision camera's band on its own.
"""

from __future__ import annotations

import dataclasses

from terranav_jax.env.sensors.camera import DepthConfig, band_rows

COLLISION_IMAGE = (50, 50)  # (H, W) of the collision camera's full image; its band is rendered


def collision_camera(obstacle_kinds=None) -> DepthConfig:
    """The collision camera (module doc) for obstacle slots of the given static kinds."""
    full = DepthConfig(height=COLLISION_IMAGE[0], width=COLLISION_IMAGE[1], obstacle_kinds=obstacle_kinds)
    return dataclasses.replace(full, rows=band_rows(full))


def reads_band_of(observed: DepthConfig | None, collision: DepthConfig) -> bool:
    """True when the observation camera's image holds the collision camera's band exactly: the
    same rays and surfaces (rendering chunk aside) and no noise."""
    if observed is None:
        return False
    same = dataclasses.replace(observed, rows=collision.rows, env_chunk=collision.env_chunk)
    return same == collision
