"""Random test worlds for the sensor tests and benchmark (not the env's scenario generator).

`random_world(key)` makes a rugged 128 x 128 height field (multi-scale noise, boulders, pits),
six cylinder and four box obstacle slots (most active, placed ahead of the vehicle) and a
tilted vehicle pose resting on the surface. Jittable and vmappable, so a benchmark can draw a
different world per env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from terranav_jax.env.world import BOX, CYLINDER, HIDDEN_Z, HeightField, Obstacles, height_at

RIDE_HEIGHT = 0.23  # chassis centre over flat ground (wheel radius 0.15 + 0.08 offset)


def euler_to_xmat(yaw, pitch, roll):
    """World-from-body rotation Rz(yaw) Ry(pitch) Rx(roll) (3, 3)."""
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    cp, sp = jnp.cos(pitch), jnp.sin(pitch)
    cr, sr = jnp.cos(roll), jnp.sin(roll)
    return jnp.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def xmat_to_quat(R):
    """(w, x, y, z) of a rotation matrix (numpy or jax, assumes w not tiny: tilts < 90 deg)."""
    w = jnp.sqrt(jnp.maximum(1.0 + R[0, 0] + R[1, 1] + R[2, 2], 1e-12)) / 2
    return jnp.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def random_heightfield(key, nrow=128, ncol=128, half=20.0, z_max=4.0, n_boulders=12, n_pits=5, rough=1.0):
    ks = jax.random.split(key, 8)
    x = jnp.linspace(-half, half, ncol)
    y = jnp.linspace(-half, half, nrow)
    X, Y = jnp.meshgrid(x, y)
    z = jnp.full((nrow, ncol), 1.5)
    for i, (n, amp) in enumerate(((6, 0.5), (16, 0.25), (40, 0.10), (ncol, 0.04))):
        g = jax.random.normal(ks[i], (n, n))
        z = z + rough * amp * jax.image.resize(g, (nrow, ncol), "cubic")
    kb = jax.random.split(ks[4], 4)
    bx = jax.random.uniform(kb[0], (n_boulders, 2), minval=-half, maxval=half)
    br = jax.random.uniform(kb[1], (n_boulders,), minval=0.6, maxval=2.0)
    bh = jax.random.uniform(kb[2], (n_boulders,), minval=0.3, maxval=1.2)
    d2 = (X[..., None] - bx[:, 0]) ** 2 + (Y[..., None] - bx[:, 1]) ** 2
    z = z + jnp.sum(bh * jnp.exp(-d2 / (2 * (br / 2) ** 2)), -1)
    kp = jax.random.split(ks[5], 3)
    px = jax.random.uniform(kp[0], (n_pits, 2), minval=-half, maxval=half)
    pr = jax.random.uniform(kp[1], (n_pits,), minval=1.0, maxval=3.0)
    pd = jax.random.uniform(kp[2], (n_pits,), minval=0.4, maxval=1.0)
    d = jnp.sqrt((X[..., None] - px[:, 0]) ** 2 + (Y[..., None] - px[:, 1]) ** 2)
    z = z - jnp.sum(pd * jnp.clip(1.0 - (d / pr) ** 2, 0.0, 1.0), -1)
    return HeightField(jnp.clip(z, 0.0, z_max).astype(jnp.float32), half, half, z_max)


def random_pose(key, hf, max_tilt_deg=15.0, extent=12.0):
    k1, k2, k3 = jax.random.split(key, 3)
    xy = jax.random.uniform(k1, (2,), minval=-extent, maxval=extent)
    yaw = jax.random.uniform(k2, (), minval=-jnp.pi, maxval=jnp.pi)
    pr = jnp.deg2rad(max_tilt_deg) * jax.random.uniform(k3, (2,), minval=-1.0, maxval=1.0)
    R = euler_to_xmat(yaw, pr[0], pr[1])
    z = height_at(hf, xy[0], xy[1]) + RIDE_HEIGHT
    return jnp.array([xy[0], xy[1], z]), R


def random_obstacles(key, hf, pos, xmat, n_cyl=6, n_box=4, p_active=0.8, near=1.2, far=9.0):
    k = n_cyl + n_box
    ks = jax.random.split(key, 8)
    heading = jnp.arctan2(xmat[1, 0], xmat[0, 0])
    dist = jax.random.uniform(ks[0], (k,), minval=near, maxval=far)
    bear = heading + jax.random.uniform(ks[1], (k,), minval=-0.7, maxval=0.7)
    ox = pos[0] + dist * jnp.cos(bear)
    oy = pos[1] + dist * jnp.sin(bear)
    kind = jnp.array([CYLINDER] * n_cyl + [BOX] * n_box, jnp.int32)
    r = jax.random.uniform(ks[2], (k,), minval=0.12, maxval=0.45)
    bxy = jax.random.uniform(ks[3], (k, 2), minval=0.2, maxval=0.8)
    hh = jax.random.uniform(ks[4], (k,), minval=0.3, maxval=1.5)
    sx = jnp.where(kind == BOX, bxy[:, 0], r)
    sy = jnp.where(kind == BOX, bxy[:, 1], r)
    size = jnp.stack([sx, sy, hh], -1)
    base = height_at(hf, ox, oy) - 0.2
    active = jax.random.uniform(ks[5], (k,)) < p_active
    oz = jnp.where(active, base + hh, HIDDEN_Z)
    yaw = jnp.where(kind == BOX, jax.random.uniform(ks[6], (k,), minval=-jnp.pi, maxval=jnp.pi), 0.0)
    return Obstacles(
        pos=jnp.stack([ox, oy, oz], -1).astype(jnp.float32),
        size=size.astype(jnp.float32),
        yaw=yaw.astype(jnp.float32),
        kind=kind,
        active=active,
    )


def random_world(key, max_tilt_deg=15.0, **hf_kw):
    """(HeightField, Obstacles, chassis_pos (3,), chassis_xmat (3, 3))."""
    k1, k2, k3 = jax.random.split(key, 3)
    hf = random_heightfield(k1, **hf_kw)
    pos, R = random_pose(k2, hf, max_tilt_deg)
    obs = random_obstacles(k3, hf, pos, R)
    return hf, obs, pos, R
