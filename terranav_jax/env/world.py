"""The world an env lives in, as plain data: the height field and the obstacle slots.

Conventions (shared by physics, sensors, `to_mujoco` and the report):

* The height field geom sits at the world origin with half extents ``(half_x, half_y)``.
  ``z[r, c]`` is the world height in metres of vertex (r, c); rows run along +y and
  columns along +x::

      x(c) = -half_x + c * 2 * half_x / (ncol - 1)
      y(r) = -half_y + r * 2 * half_y / (nrow - 1)

  MuJoCo splits cell (r, c) into two triangles along the diagonal from vertex (r, c) to
  vertex (r + 1, c + 1). ``z`` is always >= 0 and <= ``z_max`` (MuJoCo's ``size[2]``);
  MuJoCo stores ``hfield_data = z / z_max``.
* Obstacles are a fixed number K of slots. A slot is a vertical cylinder (pillar, tree
  trunk) or a yawed box. ``pos`` is the centre of the solid, ``size`` is
  (radius, radius, half_height) for a cylinder and (half_x, half_y, half_z) for a box.
  Inactive slots are hidden far below the terrain and must be ignored by every sensor.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

CYLINDER = 0
BOX = 1
HIDDEN_Z = -50.0  # where unused obstacle slots are parked (below any terrain)


@struct.dataclass
class HeightField:
    z: jnp.ndarray  # (nrow, ncol) float32, world heights in metres
    half_x: float = struct.field(pytree_node=False, default=20.0)
    half_y: float = struct.field(pytree_node=False, default=20.0)
    z_max: float = struct.field(pytree_node=False, default=4.0)

    @property
    def shape(self):
        return self.z.shape

    @property
    def cell(self):
        nrow, ncol = self.z.shape[-2:]
        return 2 * self.half_x / (ncol - 1), 2 * self.half_y / (nrow - 1)


@struct.dataclass
class Obstacles:
    pos: jnp.ndarray  # (K, 3) centre of each solid
    size: jnp.ndarray  # (K, 3) see module docstring
    yaw: jnp.ndarray  # (K,) rotation about +z (boxes only; ignored for cylinders)
    kind: jnp.ndarray  # (K,) int32, CYLINDER or BOX
    active: jnp.ndarray  # (K,) bool


def height_at(hf: HeightField, x, y):
    """Exact MuJoCo surface height at world (x, y): bilinear-on-triangles interpolation.

    Points outside the field are clamped to the border.
    """
    nrow, ncol = hf.z.shape[-2:]
    fx = (x + hf.half_x) / (2 * hf.half_x) * (ncol - 1)
    fy = (y + hf.half_y) / (2 * hf.half_y) * (nrow - 1)
    fx = jnp.clip(fx, 0.0, ncol - 1 - 1e-6)
    fy = jnp.clip(fy, 0.0, nrow - 1 - 1e-6)
    c = jnp.floor(fx).astype(jnp.int32)
    r = jnp.floor(fy).astype(jnp.int32)
    u = fx - c  # along x (columns)
    v = fy - r  # along y (rows)
    z00 = hf.z[r, c]
    z01 = hf.z[r, c + 1]
    z10 = hf.z[r + 1, c]
    z11 = hf.z[r + 1, c + 1]
    # Diagonal from (r, c) to (r+1, c+1): the triangle with u >= v holds (r, c+1).
    lower = z00 + u * (z01 - z00) + v * (z11 - z01)
    upper = z00 + v * (z10 - z00) + u * (z11 - z10)
    return jnp.where(u >= v, lower, upper)


def solid_distance(obstacles: Obstacles, point):
    """2-D distance from `point` (x, y) to each obstacle's side surface (negative inside;
    inf for inactive slots)."""
    d = point[None, :] - obstacles.pos[:, :2]
    c, s = jnp.cos(obstacles.yaw), jnp.sin(obstacles.yaw)
    local = jnp.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    q = jnp.abs(local) - obstacles.size[:, :2]
    box = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=1) + jnp.minimum(jnp.max(q, axis=1), 0.0)
    cyl = jnp.linalg.norm(d, axis=1) - obstacles.size[:, 0]
    dist = jnp.where(obstacles.kind == BOX, box, cyl)
    return jnp.where(obstacles.active, dist, jnp.inf)
