"""Procedural rough terrain, generated in-graph from a key at every reset.

The surface is ``ground_level + noise + slopes + boulders - pits - ponds``:

* noise: multi-scale cubic-B-spline value noise at up to three wavelengths, scaled to
  ``roughness.amplitude``;
* slopes and boulders: mounds of radius R, ``h * q^2 (1 + s) / (1 + s q^2)`` with
  ``q = max(0, 1 - (r/R)^2)``: a dome for sharpness s = 0, flat-topped and steep-sided for
  large s;
* pits and ponds: depressions ``d * q (1 + s) / (1 + s q)``: a bowl for s = 0, a flat floor
  with steep walls for large s; the footprint is elliptic with x/y ``aspect``;
* pillars and tree trunks (cylinder slots) and boxes (box slots) stand on the surface.

Features go around the start-goal segment (``placement.mode: corridor``) or anywhere
(``uniform``). A feature whose footprint comes within ``clearance`` of the start or the goal
is dropped, so no start or goal lies inside an obstacle or pit; with sparse convex features
this keeps every goal reachable (the tests check it with a search on the occupancy grid).
In centreline mode (``start_goal.mode: centreline``, Table V) the terrain does not depend on
the lane: features go around the centreline and keep clear of every lane's start and goal,
so the same reset key with ``ScenarioParams.lane`` = 0 .. P-1 gives P starts on one terrain.
"""

from __future__ import annotations

import jax
import numpy as np
import jax.numpy as jnp
from flax import struct

from terranav_jax.env.model import ModelSpec
from terranav_jax.env.scenario import FEATURE_WINDOW, MAX_FEATURES, ScenarioParams
from terranav_jax.env.world import BOX, CYLINDER, HIDDEN_Z, HeightField, Obstacles, height_at

SLOPES, BOULDERS, PITS, PONDS = range(4)


@struct.dataclass
class World:
    hf: HeightField
    obstacles: Obstacles
    start: jnp.ndarray  # (3,) x, y, yaw
    goal: jnp.ndarray  # (2,)
    # (4, MAX_FEATURES, 6): x, y, radius, amount (m), aspect, active; kinds SLOPES..PONDS
    features: jnp.ndarray


def _uniform(key, lo_hi, shape=()):
    return jax.random.uniform(key, shape, minval=lo_hi[0], maxval=lo_hi[1])


def _count_mask(key, lo, hi, n):
    count = jnp.floor(jax.random.uniform(key, (), minval=lo, maxval=hi + 1.0 - 1e-4))
    return jnp.arange(n) < count


def _centreline(p: ScenarioParams, spec: ModelSpec):
    """Centreline protocol geometry: starts on x = x0, goals on x = x1 = -x0, lanes y in [-w, w]."""
    half_y = spec.half_y - p.margin
    mid = 0.5 * (p.distance[0] + p.distance[1])
    return -0.5 * mid, 0.5 * mid, 0.25 * half_y


def sample_start_goal(key, p: ScenarioParams, spec: ModelSpec):
    """Start (x, y, yaw) and goal (x, y), both inside the margin, goal at the sampled distance.

    Centreline mode: the start is on lane ``p.lane`` (or a lane drawn from the key when
    ``p.lane < 0``) of ``p.centreline_points`` parallel lanes, facing the goal straight ahead.
    """
    k_d, k_phi, k_c, k_h, k_i = jax.random.split(key, 5)
    half = jnp.array([spec.half_x, spec.half_y]) - p.margin
    dist = _uniform(k_d, p.distance)
    phi = jax.random.uniform(k_phi, (), minval=-jnp.pi, maxval=jnp.pi)
    u = jnp.array([jnp.cos(phi), jnp.sin(phi)])
    room = jnp.maximum(half - 0.5 * dist * jnp.abs(u), 0.0)  # segment centre range per axis
    centre = jax.random.uniform(k_c, (2,), minval=-room, maxval=room)
    start = centre - 0.5 * dist * u
    goal = centre + 0.5 * dist * u
    x0, x1, width = _centreline(p, spec)
    drawn = jax.random.randint(k_i, (), 0, p.centreline_points)
    lane = jnp.where(p.lane >= 0, jnp.clip(p.lane, 0, p.centreline_points - 1), drawn)
    frac = jnp.where(p.centreline_points > 1, lane / jnp.maximum(p.centreline_points - 1, 1), 0.5)
    y = -width + 2 * width * frac
    start = jnp.where(p.centreline, jnp.array([x0, y]), start)
    goal = jnp.where(p.centreline, jnp.array([x1, y]), goal)
    bearing = jnp.arctan2(goal[1] - start[1], goal[0] - start[0])
    yaw = bearing + jax.random.uniform(k_h, (), minval=-1.0, maxval=1.0) * p.heading_noise
    yaw = jnp.where(p.centreline, bearing, yaw)
    return jnp.array([start[0], start[1], yaw]), goal


def _route(p: ScenarioParams, start, goal, spec: ModelSpec):
    """Where features go and what they keep clear of: (line_a, line_b) of the corridor, and
    (2, 2, 2) keep-out segments [start side, goal side] x [end a, end b].

    Random mode: the start-goal segment, and the start and goal points. Centreline mode: the
    centreline, and the segments through every lane's start and every lane's goal, so that
    the terrain does not depend on the lane and one reset key gives one terrain for all lanes.
    """
    x0, x1, width = _centreline(p, spec)
    cl = p.centreline
    line_a = jnp.where(cl, jnp.array([x0, 0.0]), start[:2])
    line_b = jnp.where(cl, jnp.array([x1, 0.0]), goal)
    pts = jnp.stack([start[:2], goal])
    segs = jnp.stack([pts, pts], axis=1)  # degenerate segments: the two points
    lanes = jnp.array([[[x0, -width], [x0, width]], [[x1, -width], [x1, width]]])
    return line_a, line_b, jnp.where(cl, lanes, segs)


def _place(key, n, p: ScenarioParams, start, goal, spec: ModelSpec):
    """n candidate centres: around the start-goal segment or uniform over the field."""
    k_t, k_s, k_u = jax.random.split(key, 3)
    seg = goal - start
    normal = jnp.array([-seg[1], seg[0]]) / (jnp.linalg.norm(seg) + 1e-6)
    t = _uniform(k_t, p.along, (n, 1))
    s = jax.random.uniform(k_s, (n, 1), minval=-1.0, maxval=1.0) * p.spread
    corridor = start + t * seg + s * normal
    half = jnp.array([spec.half_x, spec.half_y])
    uniform = jax.random.uniform(k_u, (n, 2), minval=-half, maxval=half)
    return jnp.where(p.corridor, corridor, uniform)


def _clear_of(centres, reach, segments, clearance):
    """True where the feature footprint (radius `reach`) keeps clear of every (a, b) segment."""
    a, b = segments[:, 0], segments[:, 1]  # (M, 2) each
    ab = b - a
    t = jnp.sum((centres[:, None, :] - a[None]) * ab[None], -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12)
    nearest = a[None] + jnp.clip(t, 0.0, 1.0)[..., None] * ab[None]
    d = jnp.linalg.norm(centres[:, None, :] - nearest, axis=-1)
    return jnp.all(d > reach[:, None] + clearance, axis=1)


def _features(key, p: ScenarioParams, start, goal, spec):
    keys = jax.random.split(key, 4)
    line_a, line_b, keep_out = _route(p, start, goal, spec)
    rows = []
    for kind in range(4):
        k_n, k_p, k_r, k_h, k_a = jax.random.split(keys[kind], 5)
        if kind < 2:
            row = p.mounds[kind]
            aspect = jnp.ones(MAX_FEATURES)
        else:
            row = p.hollows[kind - 2]
            aspect = _uniform(k_a, row[7:9], (MAX_FEATURES,))
        active = _count_mask(k_n, row[0], row[1], MAX_FEATURES)
        xy = _place(k_p, MAX_FEATURES, p, line_a, line_b, spec)
        radius = _uniform(k_r, row[2:4], (MAX_FEATURES,))
        amount = _uniform(k_h, row[4:6], (MAX_FEATURES,))
        reach = radius * jnp.maximum(aspect, 1.0 / aspect)
        active = active & _clear_of(xy, reach, keep_out, p.clearance)
        rows.append(jnp.concatenate([xy, radius[:, None], amount[:, None], aspect[:, None],
                                     active[:, None].astype(jnp.float32)], axis=1))
    return jnp.stack(rows)


def _axes(spec: ModelSpec):
    x = jnp.linspace(-spec.half_x, spec.half_x, spec.ncol)
    y = jnp.linspace(-spec.half_y, spec.half_y, spec.nrow)
    return x, y


def _interp_matrix(n_out: int, extent: float, wavelength: float) -> np.ndarray:
    """Cubic B-spline interpolation from a lattice of spacing `wavelength` to n_out points."""
    n_knots = int(np.ceil(2 * extent / wavelength)) + 4
    t = np.linspace(0.0, 2 * extent, n_out) / wavelength + 1.0  # lattice coordinate
    i = np.floor(t).astype(int)
    u = t - i
    basis = np.stack([(1 - u) ** 3, 3 * u**3 - 6 * u**2 + 4, -3 * u**3 + 3 * u**2 + 3 * u + 1, u**3], 1) / 6
    mat = np.zeros((n_out, n_knots), np.float32)
    for k in range(4):
        np.add.at(mat, (np.arange(n_out), np.clip(i - 1 + k, 0, n_knots - 1)), basis[:, k])
    return mat


def _noise(key, p: ScenarioParams, spec: ModelSpec, scales: tuple[float, ...]):
    """Multi-scale value noise: a random lattice per scale, smoothed by cubic B-splines.

    Written as U_y @ G @ U_x^T with fixed interpolation matrices: matmuls only, because
    transcendental functions are slow in XLA on CPU. The lattice spacings are static (they
    fix array shapes); amplitudes and weights stay traced.
    """
    field = jnp.zeros((spec.nrow, spec.ncol), jnp.float32)
    keys = jax.random.split(key, len(scales))
    for i, lam in enumerate(scales):
        uy = jnp.asarray(_interp_matrix(spec.nrow, spec.half_y, lam))
        ux = jnp.asarray(_interp_matrix(spec.ncol, spec.half_x, lam))
        lattice = jax.random.normal(keys[i], (uy.shape[1], ux.shape[1]))
        field = field + p.rough_weights[i] * (uy @ lattice @ ux.T) / 0.36  # B-spline std ~0.36
    return p.rough_amp * field / 2.5  # ~ +-amplitude at 2.5 sigma


WINDOW = FEATURE_WINDOW  # each feature is evaluated on a WINDOW x WINDOW patch around its centre


def _feature_patch(f, sharpness, mound: bool, spec: ModelSpec):
    """One feature's height change on its patch, and the patch's top-left (row, col)."""
    dx_cell = 2 * spec.half_x / (spec.ncol - 1)
    dy_cell = 2 * spec.half_y / (spec.nrow - 1)
    c0 = jnp.round((f[0] + spec.half_x) / dx_cell).astype(jnp.int32) - WINDOW // 2
    r0 = jnp.round((f[1] + spec.half_y) / dy_cell).astype(jnp.int32) - WINDOW // 2
    c0 = jnp.clip(c0, 0, spec.ncol - WINDOW)
    r0 = jnp.clip(r0, 0, spec.nrow - WINDOW)
    px = -spec.half_x + (c0 + jnp.arange(WINDOW)) * dx_cell
    py = -spec.half_y + (r0 + jnp.arange(WINDOW)) * dy_cell
    dx = px[None, :] - f[0]
    dy = py[:, None] - f[1]
    asp = f[4]
    u = ((dx / asp) ** 2 + (dy * asp) ** 2) / (f[2] ** 2)  # (r / R)^2, no sqrt needed
    inside = jnp.maximum(0.0, 1.0 - u)
    if mound:  # dome (sharpness 0) to flat-topped, steep-sided boulder (large sharpness)
        shape = inside**2 * (1.0 + sharpness) / (1.0 + sharpness * inside**2)
    else:  # bowl (sharpness 0) to flat-floored, steep-walled pit (large sharpness)
        shape = -inside * (1.0 + sharpness) / (1.0 + sharpness * inside)
    return f[5] * f[3] * shape, r0, c0


def _heights(key, p: ScenarioParams, feats, spec: ModelSpec, scales):
    if WINDOW > min(spec.nrow, spec.ncol):
        raise ValueError(f"height field must be at least {WINDOW} cells wide")
    z = p.ground_level + _noise(key, p, spec, scales)
    sharp = jnp.concatenate([p.mounds[:, 6], p.hollows[:, 6]])
    for kind in range(4):
        patches, r0, c0 = jax.vmap(lambda f: _feature_patch(f, sharp[kind], kind < 2, spec))(feats[kind])

        def add(z, item):
            patch, r, c = item
            cur = jax.lax.dynamic_slice(z, (r, c), (WINDOW, WINDOW))
            return jax.lax.dynamic_update_slice(z, cur + patch, (r, c)), None

        z, _ = jax.lax.scan(add, z, (patches, r0, c0))
    return jnp.clip(z, 0.0, spec.z_max)


def _obstacles(key, p: ScenarioParams, hf: HeightField, start, goal, spec: ModelSpec):
    n = spec.n_obstacles
    k_n1, k_n2, k_n3, k_p, k_r, k_h, k_y = jax.random.split(key, 7)
    kinds = jnp.asarray(spec.obstacle_kinds)
    slot = jnp.arange(n)
    cyl_slot = jnp.where(kinds == CYLINDER, slot, -1)
    box_slot = jnp.where(kinds == BOX, slot - spec.n_cylinders, -1)
    count = lambda k, row: jnp.floor(jax.random.uniform(k, (), minval=row[0], maxval=row[1] + 1.0 - 1e-4))
    n_pillar = count(k_n1, p.solids[0])
    n_tree = count(k_n2, p.solids[1])
    n_box = count(k_n3, p.solids[2])
    is_pillar = (cyl_slot >= 0) & (cyl_slot < n_pillar)
    is_tree = (cyl_slot >= n_pillar) & (cyl_slot < n_pillar + n_tree) & (cyl_slot < spec.n_cylinders)
    is_box = (box_slot >= 0) & (box_slot < n_box)
    row = jnp.where(is_pillar[:, None], p.solids[0], jnp.where(is_tree[:, None], p.solids[1], p.solids[2]))
    u_r = jax.random.uniform(k_r, (n,))
    u_h = jax.random.uniform(k_h, (n,))
    radius = row[:, 2] + u_r * (row[:, 3] - row[:, 2])
    height = row[:, 4] + u_h * (row[:, 5] - row[:, 4])
    line_a, line_b, keep_out = _route(p, start, goal, spec)
    xy = _place(k_p, n, p, line_a, line_b, spec)
    reach = jnp.where(kinds == BOX, radius * jnp.sqrt(2.0), radius)
    active = (is_pillar | is_tree | is_box) & _clear_of(xy, reach, keep_out, p.clearance)
    ground = jax.vmap(lambda q: height_at(hf, q[0], q[1]))(xy)
    z = ground + 0.5 * height - 0.05  # sink 5 cm so no gap shows on a slope
    pos = jnp.concatenate([xy, z[:, None]], axis=1)
    pos = jnp.where(active[:, None], pos, jnp.array([0.0, 0.0, HIDDEN_Z]))
    size = jnp.stack([radius, radius, 0.5 * height], axis=1)
    yaw = jnp.where(kinds == BOX, jax.random.uniform(k_y, (n,), maxval=jnp.pi), 0.0)
    return Obstacles(pos=pos, size=size, yaw=yaw, kind=kinds.astype(jnp.int32), active=active)


def generate(key, p: ScenarioParams, spec: ModelSpec, scales: tuple[float, ...] = (8.0, 3.0, 1.2)) -> World:
    """One world. Pure and jittable; vmap over keys for a batch."""
    k_sg, k_feat, k_noise, k_obs = jax.random.split(key, 4)
    start, goal = sample_start_goal(k_sg, p, spec)
    feats = _features(k_feat, p, start, goal, spec)
    z = _heights(k_noise, p, feats, spec, scales)
    hf = HeightField(z=z.astype(jnp.float32), half_x=spec.half_x, half_y=spec.half_y, z_max=spec.z_max)
    obstacles = _obstacles(k_obs, p, hf, start, goal, spec)
    return World(hf=hf, obstacles=obstacles, start=start, goal=goal, features=feats)
