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

*Range.* The reward and the termination read d_obs only below a distance: the collision
distance (0.8 m) and, where eq. 11's r_obs term is on, its far edge (5 m). `UGVEnv` casts the
collision camera's rays only that far (`reading_range`): d_obs then reads min(d_obs, range),
which gives every reward and termination exactly (a test checks the band pixel for pixel
against the 10 m camera's), and costs a half (0.8 m) to three quarters (5 m) of the 10 m band.
The d_obs metric reads the range where nothing is nearer.
"""

from __future__ import annotations

import dataclasses

from terranav_jax.env.sensors.camera import DepthConfig, band_rows

COLLISION_IMAGE = (50, 50)  # (H, W) of the collision camera's full image; its band is rendered


def collision_camera(obstacle_kinds=None) -> DepthConfig:
    """The collision camera (module doc) for obstacle slots of the given static kinds."""
    full = DepthConfig(height=COLLISION_IMAGE[0], width=COLLISION_IMAGE[1], obstacle_kinds=obstacle_kinds)
    return dataclasses.replace(full, rows=band_rows(full))


def reading_range(reward) -> float:
    """The farthest d_obs that a `rewards.RewardConfig`'s terms and the collision termination
    read: eq. 11's far edge where the obs term is on, else the collision distance."""
    near = float(reward.collision_distance)
    return max(near, float(reward.obs_far)) if "obs" in reward.terms else near


def reads_band_of(observed: DepthConfig | None, collision: DepthConfig) -> bool:
    """True when the observation camera's image holds the collision camera's band: the same rays
    and surfaces (rendering chunk aside), no noise, and at least its range (d_obs is then the
    image's band minimum clipped to the collision camera's range)."""
    if observed is None or observed.max_range < collision.max_range:
        return False
    same = dataclasses.replace(observed, rows=collision.rows, env_chunk=collision.env_chunk,
                               max_range=collision.max_range)
    return same == collision
