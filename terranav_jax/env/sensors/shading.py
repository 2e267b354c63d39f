"""RGB-like shaded image from the depth camera's ray caster (the RGB-only baseline [19]).

Same pixels, rays and surfaces as `render_depth`. Colour = albedo x (ambient + diffuse
Lambert term of the ugv.xml sun, direction (0.3, 0.2, -1)):

* terrain albedo from height (low: dark olive, high: sand) blended towards rock grey with
  slope (1 - n_z of the triangle's normal, MuJoCo's exact surface);
* obstacles use their ugv.xml material colours (pillar green, box cyan); their normals are
  analytic (cylinder radial / caps, box faces);
* pixels that see nothing within max_range are sky blue; a mild fog fades hits towards the sky
  colour with distance.

Returns (H, W, 3) float32 in [0, 1]. Not tuned for speed (a baseline sensor).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from terranav_jax.env.sensors import depth as _depth
from terranav_jax.env.sensors.camera import DepthConfig
from terranav_jax.env.sensors.geometry import BIG, obstacle_hit, terrain_tri
from terranav_jax.env.world import BOX

SUN_DIR = np.array([0.3, 0.2, -1.0]) / np.linalg.norm([0.3, 0.2, -1.0])
SKY = np.array([0.62, 0.76, 0.95], np.float32)
LOW = np.array([0.30, 0.36, 0.18], np.float32)
HIGH = np.array([0.72, 0.64, 0.46], np.float32)
ROCK = np.array([0.47, 0.46, 0.45], np.float32)
PILLAR = np.array([0.55, 0.75, 0.30], np.float32)
BOXC = np.array([0.20, 0.70, 0.70], np.float32)
AMBIENT, DIFFUSE, FOG = 0.35, 0.65, 0.04


def render_rgb(cfg: DepthConfig, hf, obstacles, cam_pos, cam_xmat):
    """(H, W, 3) float32 shaded image of one world from camera pose (see module doc)."""
    cam_pos = jnp.asarray(cam_pos, jnp.float32)
    R = jnp.asarray(cam_xmat, jnp.float32).reshape(3, 3)
    prep = _depth.prepare(cfg, hf, None, cam_pos, R)
    dx, dy, dz = _depth._rays(cfg, prep["R"])
    ox, oy, oz = cam_pos[0], cam_pos[1], cam_pos[2]
    lam_t = _depth.terrain_distance(cfg, hf, prep, dx, dy, dz)
    lam_t = jnp.where(lam_t <= cfg.max_range, lam_t, BIG)
    # terrain shading
    px, py = ox + lam_t * dx, oy + lam_t * dy
    h, gx, gy, _ = terrain_tri(hf, px, py)
    inv = 1.0 / jnp.sqrt(1.0 + gx * gx + gy * gy)
    nx, ny, nz = -gx * inv, -gy * inv, inv
    hn = jnp.clip(h / hf.z_max, 0.0, 1.0)[..., None]
    rock = jnp.clip(3.0 * (1.0 - nz), 0.0, 1.0)[..., None]
    alb = (LOW * (1 - hn) + HIGH * hn) * (1 - rock) + ROCK * rock
    lam = lam_t
    if obstacles is not None:
        lam_o, (onx, ony, onz), sid = obstacle_hit(obstacles, ox, oy, oz, dx, dy, dz, normals=True)
        use_o = lam_o < lam_t
        kind = obstacles.kind[jnp.maximum(sid, 0)]
        o_alb = jnp.where((kind == BOX)[..., None], BOXC, PILLAR)
        alb = jnp.where(use_o[..., None], o_alb, alb)
        nx = jnp.where(use_o, onx, nx)
        ny = jnp.where(use_o, ony, ny)
        nz = jnp.where(use_o, onz, nz)
        lam = jnp.minimum(lam_t, lam_o)
    lam = jnp.where(lam <= cfg.max_range, lam, BIG)
    lit = AMBIENT + DIFFUSE * jnp.maximum(0.0, -(nx * SUN_DIR[0] + ny * SUN_DIR[1] + nz * SUN_DIR[2]))
    col = alb * lit[..., None]
    fog = (1.0 - jnp.exp(-FOG * jnp.minimum(lam, cfg.max_range)))[..., None]
    col = col * (1 - fog) + SKY * fog
    col = jnp.where((lam < BIG)[..., None], col, SKY)
    return jnp.clip(col, 0.0, 1.0).astype(jnp.float32)
