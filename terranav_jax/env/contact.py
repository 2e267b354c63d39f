"""Sphere-on-height-field contact for MJX: one exact closest-point contact per wheel.

MJX's own sphere-hfield collider (`mjx._src.collision_convex.hfield_sphere`) runs a convex
collision of the sphere against every prism of a 2 x 2-cell patch (8 prisms) and keeps 4
contacts per pair. MJX keeps every possible contact in the constraint problem, so our four
wheels cost 16 contacts = 64 pyramidal constraint rows every physics step, and the prism tests
are the largest single cost of a step on CPU (measured: `python -m terranav_jax.benchmark
--sizes 256 --modes physics`, README).

A sphere against a triangle surface has one nearest point, and where the sphere touches the
surface that point is its contact: we compute it exactly over the same 8 triangles (the
surface MuJoCo builds from the height field: cell (r, c) split along the diagonal from vertex
(r, c) to (r + 1, c + 1)) and emit ONE contact per wheel, with MuJoCo's conventions: `dist`
< 0 when penetrating, the normal from the height field to the sphere, `pos` midway between
the two surfaces. Where a sphere touches two faces at once (a crease), the second face is
picked up at the next physics step instead of in the same one. Native MuJoCo (the oracle)
keeps its own multi-contact collider; the tests compare the two on rough terrain.

It is an option, not the default (`EnvConfig.wheel_contact`: "mjx", MJX's own collider, or
"closest", this one): it makes a physics step ~1.7x faster and passes the same oracle test, but
stage 3 of the curriculum learnt much worse on it (validation 0.67 against 0.87 for the same
keys, overturns 27 % of test episodes; docs/experiments.md, 2026-12-16), and why is not known.

MJX reads its collision table (a process-wide registry) when it sizes a Data's contacts
(`put_data`) and when it traces a step, so `wheel_contact(kind)` sets the (HFIELD, SPHERE)
entry only while such a block runs; `UGVEnv` wraps both, so envs with either choice can live in
one process.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_driver, math
from mujoco.mjx._src.collision_convex import collider
from mujoco.mjx._src.types import GeomType

NCON = 1  # contacts per sphere-hfield pair
KINDS = ("mjx", "closest")
_PAIR = (GeomType.HFIELD, GeomType.SPHERE)
_MJX_OWN = collision_driver._COLLISION_FUNC[_PAIR]  # MJX's own, as imported


def _closest_on_triangle(p, a, b, c):
    """Closest point to p on triangle (a, b, c) (all (3,)), branch-free."""
    ab, ac = b - a, c - a
    n = jnp.cross(ab, ac)
    n = n / jnp.maximum(jnp.linalg.norm(n), 1e-12)
    proj = p - n * jnp.dot(p - a, n)
    # barycentric signs of the projection: inside when all three edge tests agree
    inside = ((jnp.dot(jnp.cross(b - a, proj - a), n) >= 0) & (jnp.dot(jnp.cross(c - b, proj - b), n) >= 0)
              & (jnp.dot(jnp.cross(a - c, proj - c), n) >= 0))

    def on_segment(u, v):
        uv = v - u
        t = jnp.clip(jnp.dot(p - u, uv) / jnp.maximum(jnp.dot(uv, uv), 1e-12), 0.0, 1.0)
        return u + t * uv

    edges = jnp.stack([on_segment(a, b), on_segment(b, c), on_segment(c, a)])
    d2 = jnp.sum((edges - p) ** 2, -1)
    edge = edges[jnp.argmin(d2)]
    return jnp.where(inside, proj, edge), n


def _pair_contacts(h, s, subgrid_size):
    """Per-triangle (dist, pos, normal) of sphere `s` against every triangle of the cells
    under its footprint, in the height field's frame."""
    centre = h.mat.T @ (s.pos - h.pos)
    radius = s.size[0]
    dx = 2.0 * h.size[0] / (h.ncol - 1)
    dy = 2.0 * h.size[1] / (h.nrow - 1)
    c0 = jnp.floor((centre[0] - radius + h.size[0]) / dx).astype(jnp.int32)
    r0 = jnp.floor((centre[1] - radius + h.size[1]) / dy).astype(jnp.int32)
    nx, ny = subgrid_size

    def vertex(ci, ri):
        return jnp.stack([dx * ci - h.size[0], dy * ri - h.size[1], h.data[ci, ri] * h.size[2]])

    out = []
    for j in range(ny):
        for i in range(nx):
            ci = jnp.clip(c0 + i, 0, h.ncol - 2)
            ri = jnp.clip(r0 + j, 0, h.nrow - 2)
            v00, v11 = vertex(ci, ri), vertex(ci + 1, ri + 1)
            v01, v10 = vertex(ci, ri + 1), vertex(ci + 1, ri)  # (col, row)
            for tri in ((v00, v10, v11), (v00, v11, v01)):  # counter-clockwise seen from above
                q, n = _closest_on_triangle(centre, *tri)
                gap = centre - q
                length = jnp.sqrt(jnp.sum(gap * gap))
                # above the face the normal points from the nearest point to the centre; a
                # centre at or below it (deep penetration) takes the face's upward normal
                above = jnp.dot(gap, n) > 1e-9
                normal = jnp.where(above, gap / jnp.maximum(length, 1e-12), n)
                dist = jnp.where(above, length, -length) - radius
                out.append((dist, q + normal * (0.5 * dist), normal))
    dist, pos, normal = (jnp.stack(x) for x in zip(*out))
    return dist, pos, normal


@collider(ncon=NCON)
def hfield_sphere_closest(h, s, subgrid_size):
    """(dist, pos, frame) of the sphere `s` against height field `h`: the NCON deepest
    per-triangle contacts over the triangles of the cells under the sphere's footprint."""
    dist, pos, normal = _pair_contacts(h, s, subgrid_size)
    if NCON == 1:
        k = jnp.argmin(dist)
        dist, pos, normal = dist[k], pos[k], normal[k]
        return dist, h.mat @ pos + h.pos, math.make_frame(h.mat @ normal)
    _, k = jax.lax.top_k(-dist, NCON)
    dist, pos, normal = dist[k], pos[k], normal[k]
    pos = pos @ h.mat.T + h.pos
    return dist, pos, jax.vmap(math.make_frame)(normal @ h.mat.T)


@contextlib.contextmanager
def wheel_contact(kind: str):
    """MJX's sphere-hfield collider is `kind` ("mjx": its own; "closest": ours) inside the block."""
    if kind not in KINDS:
        raise ValueError(f"wheel_contact must be one of {KINDS}, got {kind!r}")
    old = collision_driver._COLLISION_FUNC[_PAIR]
    collision_driver._COLLISION_FUNC[_PAIR] = hfield_sphere_closest if kind == "closest" else _MJX_OWN
    try:
        yield
    finally:
        collision_driver._COLLISION_FUNC[_PAIR] = old


__all__ = ["KINDS", "NCON", "hfield_sphere_closest", "wheel_contact"]
