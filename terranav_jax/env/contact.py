"""The wheels' sphere-on-height-field contacts in MJX: three colliders (`EnvConfig.wheel_contact`).

MJX's own sphere-hfield collider (`mjx._src.collision_convex.hfield_sphere`, "mjx") runs a
convex collision of the sphere against every prism of a 2 x 2-cell patch (8 prisms), takes the
candidates within 1 mm of the deepest and keeps a manifold of 4 of them per pair. MJX keeps
every contact slot in the constraint problem, touching or not, so our four wheels cost 16
contacts = 64 pyramidal constraint rows every physics step.

"mjx2" (the default) is that collider cut to the manifold's first two points: the first
candidate and the one farthest from it. While driving, a wheel has at most two contacts in
~99 % of physics steps (docs/experiments.md, 2026-12-25); there the two are exactly MJX's
(the other two of its four are repeats, which MJX gives a positive distance and so an empty
constraint row), and the step gives the same accelerations (test). Where three or four touch,
it keeps the first and the farthest. Half the rows make a physics step ~1.2x faster.

"closest" is one exact closest-point contact per wheel over the same 8 triangles (the surface
MuJoCo builds from the height field: cell (r, c) split along the diagonal from vertex (r, c) to
(r + 1, c + 1)), with MuJoCo's conventions: `dist` < 0 when penetrating, the normal from the
height field to the sphere, `pos` midway between the two surfaces. It skips the prism tests
(~1.5x faster than "mjx") and passes the same oracle test, but stage 3 of the curriculum learnt
much worse on it (validation 0.67 against 0.87 for the same keys, overturns 27 % of test
episodes; docs/experiments.md, 2026-12-16), and the shipped policy overturns 3x as often on it:
its contacts are not MJX's (nor native MuJoCo's, which also collides prisms).

MJX reads its collision table (a process-wide registry) when it sizes a Data's contacts
(`put_data`) and when it traces a step. This module puts one entry there for the (HFIELD,
SPHERE) pair, a dispatcher that runs the collider chosen by the calling thread's innermost
`wheel_contact(kind)` block (MJX's own outside any block); `UGVEnv` wraps both in such a block.
The choice is per thread because tracing runs in the thread that calls a jitted function and
the trainer traces stages and restarts side by side in threads: a process-wide switch set and
restored by each block let one thread's exit hand another thread, still tracing, MJX's own
collider (a carry of 8 contacts came back as 16). Envs with any of the choices can live in one
process, in any threads.
"""

from __future__ import annotations

import contextlib
import threading

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_driver, math
from mujoco.mjx._src.collision_convex import _hfield_collision, _manifold_points, _sphere_convex, collider, hfield_sphere
from mujoco.mjx._src.types import GeomType

NCON = 1  # contacts per sphere-hfield pair
KINDS = ("mjx", "mjx2", "closest")
_PAIR = (GeomType.HFIELD, GeomType.SPHERE)
_MJX_OWN = hfield_sphere  # MJX's own (its registry's entry for the pair before this module's)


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


@collider(ncon=2)
def hfield_sphere_mjx2(h, s, subgrid_size):
    """MJX's `hfield_sphere` with its manifold cut to the first two points (module docstring):
    the same prism collisions, candidates and selection, in MJX's order."""
    dist, pos, n = _hfield_collision(_sphere_convex, h, s, jnp.max(s.size), subgrid_size)
    mask = dist < jnp.minimum(0, dist.min() + 1e-3)
    idx = _manifold_points(pos, mask, jnp.mean(n, axis=0))[:2]
    dist, pos, n = dist[idx], pos[idx], n[idx]
    dist = jnp.where(jnp.stack([True, idx[1] != idx[0]]), dist, 1.0)  # MJX's rule for a repeated point
    pos = jax.vmap(lambda p: h.mat @ p + h.pos)(pos)
    return dist, pos, jax.vmap(lambda v: math.make_frame(h.mat @ v))(n)


_COLLIDERS = {"mjx": _MJX_OWN, "mjx2": hfield_sphere_mjx2, "closest": hfield_sphere_closest}


class _ThreadCollider:
    """The registry's (HFIELD, SPHERE) entry: the calling thread's chosen collider (MJX's own
    when it chose none), its `ncon` too, which MJX reads when it sizes contacts."""

    def __init__(self):
        self._local = threading.local()

    def current(self):
        return getattr(self._local, "func", _MJX_OWN)

    def choose(self, func):
        self._local.func = func

    @property
    def ncon(self):
        return self.current().ncon

    def __call__(self, *args, **kwargs):
        return self.current()(*args, **kwargs)


_DISPATCH = _ThreadCollider()
collision_driver._COLLISION_FUNC[_PAIR] = _DISPATCH


@contextlib.contextmanager
def wheel_contact(kind: str):
    """MJX's sphere-hfield collider is `kind` (one of KINDS) inside the block, in this thread."""
    if kind not in KINDS:
        raise ValueError(f"wheel_contact must be one of {KINDS}, got {kind!r}")
    old = _DISPATCH.current()
    _DISPATCH.choose(_COLLIDERS[kind])
    try:
        yield
    finally:
        _DISPATCH.choose(old)


__all__ = ["KINDS", "NCON", "hfield_sphere_closest", "hfield_sphere_mjx2", "wheel_contact"]
