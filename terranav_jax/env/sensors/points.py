"""Local point cloud P_C (paper III-A-2-a): map points in a crop box, SOR, then N of them.

Pipeline for one env (all shapes static; validity masks instead of dynamic sizes):

1. *Map points* (the paper's A-LOAM map stands for the complete surface, not a line-of-sight
   scan). Terrain: a ``grid`` x ``grid`` lattice over the box footprint in the vehicle's
   HEADING frame (yaw only, gravity aligned), each lattice point lifted onto the exact surface
   (`geometry.terrain_height`); lattice points under an active obstacle are dropped. Obstacles:
   the ``obstacle_slots`` active slots nearest to the vehicle each get ``obstacle_points``
   points on their visible surface (side wall in ``obstacle_levels`` rings of
   ``obstacle_ring`` points, plus a top cap); side points below the terrain are dropped.
   The counts are chosen so that a typical pillar (r 0.3 m, 1.5-2 m tall) is sampled about
   as densely as the terrain lattice: SOR would otherwise take a sparse wall for outliers.
   Slots farther away cannot reach the crop box in practice and cost nothing.
2. *Map noise and outliers*: every point moves by N(0, map_noise^2) per axis, and
   ``n_outliers`` extra points are drawn uniformly in the crop box (deterministic from the key).
3. *Crop box*: points are expressed in the VEHICLE frame (``frame="chassis"``, the default:
   x forward, y left, z up, origin at the chassis centre; or ``frame="heading"``, our option:
   the same origin and heading but gravity aligned, z up against gravity, so the vehicle's own
   roll and pitch show in the cloud, see `PointConfig.frame`) and kept where |x - box_forward| <= box[0],
   |y| <= box[1], |z| <= box[2]: the paper's 5 m x 5 m x 6 m CropBox centred on the vehicle
   when ``box_forward`` = 0 (the default). ``box_forward`` > 0 moves the box's centre that
   far ahead along the chassis x axis (our option): the same points then see farther ahead
   and less behind. The terrain lattice and the outliers move with it.
4. *Statistical outlier removal* (PCL's StatisticalOutlierRemoval): for each valid point the
   mean distance to its ``sor_k`` nearest valid neighbours; a point is dropped when that exceeds
   mean + ``sor_alpha`` * std over the valid points. The neighbour search follows the map's
   layout (`sor_mask_lattice`): lattice points look at lattice cells within +-2 and at the
   lowest obstacle points of the cells within +-1, obstacle points at their own solid and the
   lattice around them, outliers at everything. That gives the brute-force answer (`sor_mask`)
   but where two solids nearly touch, at ~1/7 of the C x C cost.
5. *N points*: when at most ``n_points`` survive, all of them, by compaction; otherwise the
   ``n_points`` with the largest `sampling_scale`, a coarse-to-fine thinning of the map's
   regular layouts as FPS would do it (`select_points`). The paper samples with farthest-point sampling (`farthest_point_sampling`
   is kept as the reference): ~n_points sequential steps over all candidates, the largest cost
   of the whole pipeline, for a result a max-pooled PointNet cannot tell apart when at most
   n_points survive. If fewer than n_points survive, the tail repeats a kept point and
   ``mask`` is False there (duplicates do not change a max-pooled PointNet feature).

In the vehicle frame the wheels' contact plane is z = -(0.08 + 0.15) = -0.23 m
(`WHEEL_PLANE_Z`): flat ground under a level vehicle lies on it, pits below it, obstacles
above it.

Cost: C = grid^2 + K * obstacle_points + n_outliers candidates, each compared with a few dozen
neighbours (SOR), and one sort of C (selection); see `PointConfig.paper` / `PointConfig.cpu`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from terranav_jax.env.sensors.batching import staged_vmap
from terranav_jax.env.sensors.geometry import inside_obstacles, terrain_height
from terranav_jax.env.world import BOX

WHEEL_PLANE_Z = -0.23  # wheel contact plane in the chassis frame (wheel centre -0.08, radius 0.15)


@dataclasses.dataclass(frozen=True)
class PointConfig:
    n_points: int = 128
    grid: int = 14
    obstacle_slots: int = 3  # nearest active slots that are sampled
    obstacle_ring: int = 6  # side-wall points per ring
    obstacle_levels: int = 5  # rings per slot
    obstacle_top: int = 3  # top-cap points per slot (centre first)
    box: tuple[float, float, float] = (2.5, 2.5, 3.0)  # half extents (5 x 5 x 6 m)
    box_forward: float = 0.0  # box centre ahead of the chassis centre, m (0: the paper's)
    # The frame the points are expressed (and cropped) in, origin at the chassis centre in both:
    # "chassis" (x forward, y left, z up of the tilted chassis) or "heading" (yaw only, gravity
    # aligned). Our reading of the paper is open here: its points come from a gravity-aligned
    # A-LOAM map, cropped around the vehicle. In the chassis frame the ground under a vehicle on
    # a 15 degree slope looks level, so the cloud cannot tell the slope (and the tilt penalty
    # and overturns that follow) from flat ground; in the heading frame it can.
    frame: str = "chassis"
    map_noise: float = 0.02
    n_outliers: int = 8
    sor_k: int = 4
    sor_alpha: float = 1.0
    # How N points are taken from the survivors: "select" (all of them by compaction when at most
    # N survive, else the coarse-to-fine thinning of `select_points`) or "fps" (farthest-point
    # sampling, the paper's: N sequential steps, the slow part of the cloud at paper size).
    sampler: str = "select"
    env_chunk: int = 16  # envs per chunk of the map + SOR stage under vmap on CPU (GPU: the whole batch)
    select_chunk: int = 16  # envs per chunk of the point selection under vmap on CPU (GPU: the whole batch)

    @staticmethod
    def paper() -> "PointConfig":
        """1024 points from 32 x 32 terrain + 3 x 128 obstacle candidates (+16 outliers)."""
        return PointConfig(
            n_points=1024,
            grid=32,
            obstacle_ring=12,
            obstacle_levels=10,
            obstacle_top=8,
            n_outliers=16,
            env_chunk=8,
        )

    @staticmethod
    def cpu() -> "PointConfig":
        """128 points from 14 x 14 terrain + 3 x 33 obstacle candidates (+8 outliers)."""
        return PointConfig()

    @property
    def obstacle_points(self) -> int:
        return self.obstacle_ring * self.obstacle_levels + self.obstacle_top

    def n_candidates(self, n_slots: int) -> int:
        """Candidate count C."""
        return self.grid * self.grid + min(n_slots, self.obstacle_slots) * self.obstacle_points + self.n_outliers

    def __post_init__(self):
        if self.obstacle_ring < 1 or self.obstacle_levels < 0 or self.obstacle_top < 0:
            raise ValueError("PointConfig obstacle layout counts must be non-negative (ring >= 1)")
        if self.sor_k < 1:
            raise ValueError("PointConfig.sor_k must be >= 1")
        if self.frame not in ("chassis", "heading"):
            raise ValueError(f"PointConfig.frame must be 'chassis' or 'heading', got {self.frame!r}")
        if self.sampler not in ("select", "fps"):
            raise ValueError(f"PointConfig.sampler must be 'select' or 'fps', got {self.sampler!r}")
        if not abs(float(self.box_forward)) <= float(self.box[0]):
            raise ValueError(f"PointConfig.box_forward must be in [-box[0], box[0]] = "
                             f"[{-self.box[0]}, {self.box[0]}] (the vehicle stays in its box), got {self.box_forward}")

    @property
    def box_centre(self) -> np.ndarray:
        """The crop box's centre in the vehicle frame, (3,) float32."""
        return np.array([self.box_forward, 0.0, 0.0], np.float32)


# ----------------------------------------------------------------------------- candidates
def _obstacle_layout(cfg: PointConfig):
    """Static per-slot layout: (angle, level fraction or -1 for the top cap, cap radius frac)."""
    n_ring, n_top = cfg.obstacle_ring, cfg.obstacle_top
    ang, lev, rad = [], [], []
    for lvl in range(cfg.obstacle_levels):
        for i in range(n_ring):
            ang.append(2 * np.pi * (i + 0.5 * (lvl % 2)) / n_ring)
            lev.append((lvl + 0.5) / cfg.obstacle_levels)
            rad.append(1.0)
    for i in range(n_top):
        ang.append(0.0 if i == 0 else 2 * np.pi * (i - 1) / max(n_top - 1, 1))
        rad.append(0.0 if i == 0 else 0.6)
        lev.append(-1.0)
    return np.array(ang, np.float32), np.array(lev, np.float32), np.array(rad, np.float32)


def nearest_slots(cfg: PointConfig, obstacles, xy):
    """Indices of the ``obstacle_slots`` active slots whose footprint is nearest to xy."""
    k = obstacles.pos.shape[0]
    d = jnp.hypot(obstacles.pos[:, 0] - xy[0], obstacles.pos[:, 1] - xy[1]) - jnp.max(obstacles.size[:, :2], -1)
    d = jnp.where(obstacles.active, d, jnp.inf)
    m = min(cfg.obstacle_slots, k)
    return jax.lax.top_k(-d, m)[1]


def obstacle_surface_points(cfg: PointConfig, obstacles, slots=None):
    """(M * P, 3) world points on the side wall and top cap of each slot in ``slots`` (all
    slots if None), and their validity (active slots only)."""
    if slots is not None:
        obstacles = jax.tree.map(lambda a: a[slots], obstacles)
    ang, lev, rad = (jnp.asarray(a) for a in _obstacle_layout(cfg))
    ca, sa = jnp.cos(ang), jnp.sin(ang)

    def one(pos, size, yaw, kind, active):
        box = kind == BOX
        # box: the ray from the centre at angle a meets the rectangle at scale 1/max(|c|/hx, |s|/hy)
        scale = 1.0 / jnp.maximum(jnp.abs(ca) / size[0], jnp.abs(sa) / size[1])
        lx = jnp.where(box, ca * scale, ca * size[0]) * rad
        ly = jnp.where(box, sa * scale, sa * size[0]) * rad
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        wx = pos[0] + c * lx - s * ly
        wy = pos[1] + s * lx + c * ly
        z_top = pos[2] + size[2]
        wz = jnp.where(lev < 0, z_top, pos[2] - size[2] + lev * 2 * size[2])
        return jnp.stack([wx, wy, wz], -1), jnp.broadcast_to(active, ang.shape)

    pts, ok = jax.vmap(one)(obstacles.pos, obstacles.size, obstacles.yaw, obstacles.kind, obstacles.active)
    return pts.reshape(-1, 3), ok.reshape(-1)


def map_points(cfg: PointConfig, hf, obstacles, chassis_pos, chassis_xmat, key):
    """(C, 3) candidate points in the vehicle frame (noise and outliers included) and validity."""
    R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
    pos = jnp.asarray(chassis_pos, jnp.float32)
    hx = R[0, 0]
    hy = R[1, 0]
    inv = jax.lax.rsqrt(jnp.maximum(hx * hx + hy * hy, 1e-12))
    hx, hy = hx * inv, hy * inv
    g = (np.arange(cfg.grid, dtype=np.float32) + 0.5) / cfg.grid * 2.0 - 1.0
    U, V = np.meshgrid(g * cfg.box[0] + cfg.box_forward, g * cfg.box[1])
    U, V = jnp.asarray(U.ravel()), jnp.asarray(V.ravel())
    wx = pos[0] + hx * U - hy * V
    wy = pos[1] + hy * U + hx * V
    wz = terrain_height(hf, wx, wy)
    t_ok = wz > -1e3  # on the field
    pts = [jnp.stack([wx, wy, wz], -1)]
    oks = [t_ok]
    if obstacles is not None:
        t_ok = t_ok & ~inside_obstacles(obstacles, wx, wy, wz, margin=0.02)
        oks = [t_ok]
        centre_xy = pos[:2] + cfg.box_forward * jnp.stack([hx, hy])  # slots nearest the box
        op, o_ok = obstacle_surface_points(cfg, obstacles, nearest_slots(cfg, obstacles, centre_xy))
        o_ok = o_ok & (op[:, 2] >= terrain_height(hf, op[:, 0], op[:, 1]) - 0.02)
        pts.append(op)
        oks.append(o_ok)
    P = jnp.concatenate(pts, 0)
    ok = jnp.concatenate(oks, 0)
    k_noise, k_out = jax.random.split(key)
    P = P + cfg.map_noise * jax.random.normal(k_noise, P.shape, jnp.float32)
    # to the vehicle frame: R^T (p - pos)
    d = P - pos
    Pv = jnp.stack([d[:, 0] * R[0, k] + d[:, 1] * R[1, k] + d[:, 2] * R[2, k] for k in range(3)], -1)
    if cfg.n_outliers > 0:
        box = jnp.asarray(cfg.box, jnp.float32)
        out = jax.random.uniform(k_out, (cfg.n_outliers, 3), jnp.float32, -1.0, 1.0) * box + cfg.box_centre
        Pv = jnp.concatenate([Pv, out], 0)
        ok = jnp.concatenate([ok, jnp.ones(cfg.n_outliers, bool)], 0)
    inbox = jnp.all(jnp.abs(Pv - cfg.box_centre) <= jnp.asarray(cfg.box, jnp.float32), -1)
    return Pv, ok & inbox


def _coarseness(index, n):
    """Hierarchy level of position `index` of n evenly spaced ones: the trailing zero bits of
    the index (0 -> the coarsest level), as farthest-point sampling visits a regular layout."""
    top = int(np.ceil(np.log2(max(n, 2))))
    index = np.asarray(index)
    level = np.zeros(index.shape, np.int32)
    for b in range(top):
        level += ((index % (2 ** (b + 1))) == 0)
    return level


def sampling_scale(cfg: PointConfig, obstacles, slots=None):
    """(C,) the spacing (m) at which farthest-point sampling would take each map point.

    FPS over a regular layout takes it coarse to fine: every 2^l-th point of a row of spacing
    h when the picks are h 2^l apart. The map's points lie on regular layouts (the terrain
    lattice, each solid's rings and levels), so a point's scale is its layout spacing times
    2^(its hierarchy level), the smaller over its two layout axes; outliers (isolated, taken
    first by FPS) get the largest. A fixed jitter below 1 % orders the points of one level
    evenly over space. `select_points` keeps the largest scales."""
    G = cfg.grid
    h = 2.0 * float(np.mean(cfg.box[:2])) / G
    i, j = np.arange(G * G) % G, np.arange(G * G) // G
    ci, cj = _coarseness(i, G), _coarseness(j, G)
    # at one level FPS takes the cell centres (both indices odd there: h 2^l sqrt(2) from the
    # coarser points) before the edge midpoints (h 2^l)
    lattice = h * 2.0 ** np.minimum(ci, cj) * np.where(ci == cj, 1.2, 1.0)
    parts = [jnp.asarray(lattice, jnp.float32)]
    if obstacles is not None:
        if slots is not None:
            obstacles = jax.tree.map(lambda a: a[slots], obstacles)
        n_ring, n_lev, n_top = cfg.obstacle_ring, cfg.obstacle_levels, cfg.obstacle_top
        a_idx = np.concatenate([np.tile(np.arange(n_ring), n_lev), np.maximum(np.arange(n_top) - 1, 0)])
        l_idx = np.concatenate([np.repeat(np.arange(n_lev), n_ring), np.zeros(n_top, int)])
        a_lev = 2.0 ** np.concatenate([_coarseness(a_idx[: n_ring * n_lev], n_ring),
                                       _coarseness(a_idx[n_ring * n_lev:], max(n_top - 1, 1))])
        l_lev = 2.0 ** np.concatenate([_coarseness(l_idx[: n_ring * n_lev], n_lev), np.full(n_top, 8.0)])
        ring = np.arange(n_ring * n_lev + n_top) < n_ring * n_lev
        centre = np.arange(n_ring * n_lev + n_top) == n_ring * n_lev  # the cap's centre point
        radius = jnp.mean(obstacles.size[:, :2], -1)[:, None]
        d_around = 2.0 * np.pi * radius * jnp.where(ring, 1.0, 0.6) / jnp.where(ring, n_ring, max(n_top - 1, 1))
        d_up = 2.0 * obstacles.size[:, 2:3] / max(n_lev, 1)
        scale = jnp.minimum(d_around * a_lev, d_up * l_lev)
        scale = jnp.where(centre, 2.0 * radius, scale)
        parts.append(scale.reshape(-1))
    if cfg.n_outliers > 0:
        parts.append(jnp.full((cfg.n_outliers,), 10.0, jnp.float32))
    scale = jnp.concatenate(parts)
    jitter = np.random.default_rng(0).random(scale.shape[0]).astype(np.float32)
    return scale * (1.0 + 0.01 * jitter)


# ----------------------------------------------------------------------------- SOR / selection
def _mean_knn(cfg: PointConfig, d2):
    """Mean distance to the ``sor_k`` nearest of each row of candidate squared distances d2
    (+inf for non-candidates; inf when a row has fewer than k candidates). ``sor_k`` passes of
    "row min, then mask it out" (a fori_loop; ~4x cheaper than lax.top_k on XLA:CPU); exactly
    tied distances count once."""
    k = min(cfg.sor_k, d2.shape[1])

    def body(_, c):
        d2, acc = c
        m = jnp.min(d2, -1)
        return jnp.where(d2 <= m[:, None], jnp.inf, d2), acc + jnp.sqrt(m)

    _, acc = jax.lax.fori_loop(0, k, body, (d2, jnp.zeros((d2.shape[0],), jnp.float32)))
    return acc / k


def _k_smallest(d2, k: int):
    """The k smallest squared distances of each row, ascending (k arrays (Q,)): k passes of
    "row min, then mask it out", as `_mean_knn`."""
    out = []
    for _ in range(k):
        m = jnp.min(d2, -1)
        out.append(m)
        d2 = jnp.where(d2 <= m[:, None], jnp.inf, d2)
    return out


def _merge_smallest(best, more):
    """The len(best) smallest of two ascending lists of per-row values (insertion)."""
    best = list(best)
    for x in more:
        for i in range(len(best)):
            best[i], x = jnp.minimum(best[i], x), jnp.maximum(best[i], x)
    return best


def _sor_verdict(cfg: PointConfig, md, valid):
    """SOR's verdict from each point's mean k-NN distance: kept when finite and at most
    mean + sor_alpha * std over the valid points."""
    fin = valid & jnp.isfinite(md)
    n = jnp.maximum(jnp.sum(fin), 1)
    mu = jnp.sum(jnp.where(fin, md, 0.0)) / n
    var = jnp.sum(jnp.where(fin, (md - mu) ** 2, 0.0)) / n
    return fin & (md <= mu + cfg.sor_alpha * jnp.sqrt(var))


def _sor_threshold(cfg: PointConfig, d2, valid):
    return _sor_verdict(cfg, _mean_knn(cfg, d2), valid)


def sor_mask(cfg: PointConfig, P, valid):
    """Statistical outlier removal of any point set: the valid points that survive (C,) bool.

    Exact k nearest neighbours by brute force (squared distances from one matmul)."""
    C = P.shape[0]
    r2 = jnp.sum(P * P, -1)
    d2 = jnp.maximum(r2[:, None] + r2[None, :] - 2.0 * (P @ P.T), 0.0)
    bad = ~(valid[:, None] & valid[None, :]) | jnp.eye(C, dtype=bool)
    return _sor_threshold(cfg, jnp.where(bad, jnp.inf, d2), valid)


STENCIL = 2  # lattice neighbours within +-2 cells are candidates
WALL_STENCIL = 1  # obstacle points within +-1 cell of a lattice point are candidates
WALL_CAP = 2  # ... the lowest WALL_CAP of them per cell (the ones nearest the ground)
CROSS_SLOT_K = 3  # an obstacle point takes this many nearest points of the other slots


def _lattice_stencil(G, i, j, valid, own):
    """Candidate lattice rows (Q, S) within +-STENCIL cells of cells (i, j), and their validity."""
    offs = np.array([(di, dj) for dj in range(-STENCIL, STENCIL + 1) for di in range(-STENCIL, STENCIL + 1)], np.int32)
    ci = i[:, None] + offs[None, :, 0]
    cj = j[:, None] + offs[None, :, 1]
    inside = (ci >= 0) & (ci < G) & (cj >= 0) & (cj < G)
    cand = jnp.clip(cj, 0, G - 1) * G + jnp.clip(ci, 0, G - 1)
    return cand, inside & (cand != own[:, None]) & valid[cand]


def _d2(P, q_rows, cand, ok):
    """Squared distances (Q, S) from points P[q_rows] to candidates P[cand], inf where not ok."""
    d = P[cand] - P[q_rows][:, None, :]
    return jnp.where(ok, jnp.sum(d * d, -1), jnp.inf)


def _d2_dense(A, B, ok):
    """Squared distances (|A|, |B|) between two point blocks (one matmul), inf where not ok."""
    d2 = jnp.sum(A * A, -1)[:, None] + jnp.sum(B * B, -1)[None, :] - 2.0 * (A @ B.T)
    return jnp.where(ok, jnp.maximum(d2, 0.0), jnp.inf)


def _lattice_slabs(G, P_lat, v_lat):
    """(G^2, (2 STENCIL + 1)^2 - 1) squared distances from each lattice point to the lattice
    points within +-STENCIL cells, as shifted copies of the grid (no gathers), inf where a
    neighbour is missing (off the grid or invalid)."""
    Pg = P_lat.reshape(G, G, 3)
    Vg = v_lat.reshape(G, G)
    s = STENCIL
    Pp = jnp.pad(Pg, ((s, s), (s, s), (0, 0)))
    Vp = jnp.pad(Vg, ((s, s), (s, s)))
    out = []
    for dj in range(-s, s + 1):
        for di in range(-s, s + 1):
            if di == 0 and dj == 0:
                continue
            Q = Pp[s + dj:s + dj + G, s + di:s + di + G]
            ok = Vp[s + dj:s + dj + G, s + di:s + di + G] & Vg
            out.append(jnp.where(ok, jnp.sum((Q - Pg) ** 2, -1), jnp.inf).reshape(-1))
    return jnp.stack(out, 1)


def _mean_knn_structured(cfg: PointConfig, P, valid, lat_i, lat_j, slot_points: int):
    """Mean k-NN distance of every point, searching only where its neighbours can be.

    Rows of P: the G x G terrain lattice (row-major), then the points of the sampled obstacle
    slots, then the outliers (see `map_points`). Candidates per query:

    * lattice point: the lattice points within +-STENCIL cells; the obstacle points in the
      cells within +-WALL_STENCIL, the lowest WALL_CAP per cell (a wall stacks its rings in
      one cell; the lowest are nearest the ground); every outlier;
    * obstacle point: every point of its own slot, the lattice points within +-STENCIL cells
      of its own cell, every outlier, and the CROSS_SLOT_K nearest points of the other slots;
    * outlier: every point (they are few and far from everything).
    """
    G = cfg.grid
    n_lat = G * G
    C = P.shape[0]
    n_obs = C - n_lat - cfg.n_outliers
    own = jnp.arange(C, dtype=jnp.int32)
    v_lat, v_obs, v_out = valid[:n_lat], valid[n_lat:n_lat + n_obs], valid[n_lat + n_obs:]
    P_lat, P_obs, P_out = P[:n_lat], P[n_lat:n_lat + n_obs], P[n_lat + n_obs:]
    li, lj = own[:n_lat] % G, own[:n_lat] // G  # a lattice point's own cell
    # -- lattice queries
    parts = [_lattice_slabs(G, P_lat, v_lat)]
    if n_obs > 0:
        obs_rows = own[n_lat:n_lat + n_obs]
        oi, oj = lat_i[n_lat:n_lat + n_obs], lat_j[n_lat:n_lat + n_obs]
        in_grid = (oi >= 0) & (oi < G) & (oj >= 0) & (oj < G) & v_obs
        cell = jnp.where(in_grid, oj * G + oi, n_lat)  # off-grid / invalid points sort last
        order = jnp.lexsort((P_obs[:, 2], cell))  # by cell, lowest first
        cell_sorted = cell[order]
        start = jnp.searchsorted(cell_sorted, jnp.arange(n_lat, dtype=cell.dtype), side="left")
        end = jnp.searchsorted(cell_sorted, jnp.arange(n_lat, dtype=cell.dtype), side="right")
        offs = np.array([(di, dj) for dj in range(-WALL_STENCIL, WALL_STENCIL + 1)
                         for di in range(-WALL_STENCIL, WALL_STENCIL + 1)], np.int32)
        ci, cj = li[:, None] + offs[None, :, 0], lj[:, None] + offs[None, :, 1]
        inside = (ci >= 0) & (ci < G) & (cj >= 0) & (cj < G)
        c = jnp.clip(cj, 0, G - 1) * G + jnp.clip(ci, 0, G - 1)  # (L, 9)
        slot = start[c][:, :, None] + jnp.arange(WALL_CAP)[None, None, :]  # (L, 9, cap)
        w_ok = (inside[:, :, None] & (slot < end[c][:, :, None])).reshape(n_lat, -1)
        w_cand = obs_rows[order[jnp.minimum(slot, n_obs - 1)]].reshape(n_lat, -1)
        parts.append(_d2(P, own[:n_lat], w_cand, w_ok))
    if cfg.n_outliers > 0:
        parts.append(_d2_dense(P_lat, P_out, v_out[None, :]))
    d2 = jnp.concatenate(parts, 1)
    md = [_mean_knn(cfg, jnp.where(v_lat[:, None], d2, jnp.inf))]
    # -- obstacle queries: the k nearest in their own slot, the lattice around them and the
    # outliers, merged with the CROSS_SLOT_K nearest of the other slots (exact unless more of
    # a point's k nearest lie on other solids)
    if n_obs > 0:
        n_slots = n_obs // slot_points
        slot_of = jnp.arange(n_obs) // slot_points
        d2_all = _d2_dense(P_obs, P_obs, v_obs[None, :] & ~jnp.eye(n_obs, dtype=bool))
        same = slot_of[:, None] == slot_of[None, :]
        own_block = jnp.take_along_axis(d2_all, (slot_of[:, None] * slot_points + jnp.arange(slot_points)[None, :]),
                                        axis=1)
        cand, ok = _lattice_stencil(G, oi, oj, valid, obs_rows)
        parts = [own_block, _d2(P, obs_rows, cand, ok)]
        if cfg.n_outliers > 0:
            parts.append(_d2_dense(P_obs, P_out, v_out[None, :]))
        d2 = jnp.where(v_obs[:, None], jnp.concatenate(parts, 1), jnp.inf)
        near = _k_smallest(d2, cfg.sor_k)
        if n_slots > 1:
            other = jnp.where(same | ~v_obs[:, None], jnp.inf, d2_all)
            near = _merge_smallest(near, _k_smallest(other, min(CROSS_SLOT_K, cfg.sor_k)))
        md.append(jnp.mean(jnp.sqrt(jnp.stack(near, 0)), 0))
    # -- outlier queries: brute force against every point
    if cfg.n_outliers > 0:
        ok = v_out[:, None] & valid[None, :] & (own[n_lat + n_obs:, None] != own[None, :])
        md.append(_mean_knn(cfg, _d2_dense(P_out, P, ok)))
    return jnp.concatenate(md)


def sor_mask_lattice(cfg: PointConfig, P, valid, lat_i, lat_j, slot_points: int | None = None):
    """`sor_mask` for the map's candidate layout (`map_points`), without the C x C matrix:
    the structured neighbour search of `_mean_knn_structured`. lat_i, lat_j: rounded
    heading-frame lattice coordinates of every point (`lattice_coords`). Its verdict equals
    brute force except where two solids nearly touch or the terrain is steeper than ~60 deg
    over two cells (tests: the share of differing points on random worlds)."""
    slot_points = cfg.obstacle_points if slot_points is None else slot_points
    return _sor_verdict(cfg, _mean_knn_structured(cfg, P, valid, lat_i, lat_j, slot_points), valid)


def lattice_coords(cfg: PointConfig, P, chassis_xmat):
    """Rounded heading-frame lattice coordinates (i along u, j along v) of vehicle-frame points."""
    R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
    hx, hy = R[0, 0], R[1, 0]
    inv = jax.lax.rsqrt(jnp.maximum(hx * hx + hy * hy, 1e-12))
    hx, hy = hx * inv, hy * inv
    wx = R[0, 0] * P[:, 0] + R[0, 1] * P[:, 1] + R[0, 2] * P[:, 2]
    wy = R[1, 0] * P[:, 0] + R[1, 1] * P[:, 1] + R[1, 2] * P[:, 2]
    u = hx * wx + hy * wy
    v = -hy * wx + hx * wy
    G = cfg.grid
    i = jnp.round(((u - cfg.box_forward) / cfg.box[0] + 1.0) * 0.5 * G - 0.5).astype(jnp.int32)
    j = jnp.round((v / cfg.box[1] + 1.0) * 0.5 * G - 0.5).astype(jnp.int32)
    return i, j


def farthest_point_sampling(P, valid, n: int):
    """Indices (n,) of FPS over the valid rows of P (C, 3), and the count of distinct picks."""
    C = P.shape[0]
    r2 = jnp.sum(P * P, -1)
    first = jnp.argmin(jnp.where(valid, r2, jnp.inf)).astype(jnp.int32)
    min_d = jnp.where(valid, jnp.inf, -1.0)
    idx = jnp.zeros((n,), jnp.int32).at[0].set(first)
    iota = jnp.arange(C, dtype=jnp.int32)
    X, Y, Z = P[:, 0], P[:, 1], P[:, 2]

    def body(i, c):
        min_d, idx, last = c
        p = P[last]
        d2 = (X - p[0]) ** 2 + (Y - p[1]) ** 2 + (Z - p[2]) ** 2
        min_d = jnp.minimum(min_d, d2)
        # argmax as max + min-index: two plain reductions, ~2.5x faster than XLA:CPU's argmax
        nxt = jnp.min(jnp.where(min_d >= jnp.max(min_d), iota, C)).astype(jnp.int32)
        return min_d, idx.at[i].set(nxt), nxt

    _, idx, _ = jax.lax.fori_loop(1, n, body, (min_d, idx, first))
    n_valid = jnp.minimum(jnp.sum(valid), n)
    return idx, n_valid


def select_points(P, keep, scale, n: int):
    """Indices (n,) of the points P_C keeps, and how many are distinct.

    When at most n points survive, all of them (compaction by a prefix sum; the tail repeats
    the first), so a max-pooled PointNet sees exactly the set farthest-point sampling would
    give. When more survive, the n with the largest ``scale`` (`sampling_scale`: the spacing at
    which FPS would take each point; ties by index): a coarse-to-fine thinning of every layout
    like FPS's, but not FPS's exact set (tests state the difference). The n-th largest scale is
    found by bisection on the float's bits (32 counting passes, no sort). With no survivor,
    index 0 (as FPS)."""
    C = P.shape[0]
    score = jnp.where(keep, scale, -jnp.inf)
    # order-preserving uint32 key of a float32 (larger float -> larger key)
    bits = jax.lax.bitcast_convert_type(score, jnp.uint32)
    key = jnp.where(bits >> 31 == 1, ~bits, bits | jnp.uint32(0x80000000))

    def bisect(_, lo_hi):  # the largest threshold t with count(key >= t) >= n
        lo, hi = lo_hi
        gap = hi - lo
        mid = lo + (gap >> 1) + (gap & 1)  # ceil((lo + hi) / 2) without overflow
        ok = jnp.sum(key >= mid) >= n
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid - 1)

    t, _ = jax.lax.fori_loop(0, 32, bisect, (jnp.uint32(0), jnp.uint32(0xFFFFFFFF)))
    n_kept = jnp.sum(keep)
    above = key > t
    # every point above the threshold, then points at it (in index order) until n are taken
    at = (key == t) & keep
    take_at = jnp.cumsum(at) <= n - jnp.sum(above & keep)
    chosen = jnp.where(n_kept > n, (above & keep) | (at & take_at), keep)
    pos = jnp.cumsum(chosen) - 1
    idx = jnp.zeros((n,), jnp.int32).at[jnp.where(chosen, pos, n)].set(jnp.arange(C, dtype=jnp.int32), mode="drop")
    n_valid = jnp.minimum(n_kept, n)
    return jnp.where(jnp.arange(n) < n_valid, idx, idx[0]), n_valid


def _stage_sor(cfg, hf, obstacles, chassis_pos, chassis_xmat, key):
    P, ok = map_points(cfg, hf, obstacles, chassis_pos, chassis_xmat, key)
    slot_points = cfg.obstacle_points if obstacles is not None else 1
    md = _mean_knn_structured(cfg, P, ok, *lattice_coords(cfg, P, chassis_xmat), slot_points)
    slots = None
    if obstacles is not None:  # the slots map_points sampled (nearest the box centre)
        R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
        head = R[:2, 0] * jax.lax.rsqrt(jnp.maximum(R[0, 0] ** 2 + R[1, 0] ** 2, 1e-12))
        slots = nearest_slots(cfg, obstacles, jnp.asarray(chassis_pos, jnp.float32)[:2] + cfg.box_forward * head)
    return P, _sor_verdict(cfg, md, ok), sampling_scale(cfg, obstacles, slots)


def _stage_select(cfg, P, keep, scale):
    if cfg.sampler == "fps":
        idx, n_valid = farthest_point_sampling(P, keep, cfg.n_points)
    else:
        idx, n_valid = select_points(P, keep, scale, cfg.n_points)
    return P[idx].astype(jnp.float32), jnp.arange(cfg.n_points) < n_valid


_FNS: dict = {}


def heading_matrix(chassis_xmat):
    """World-from-heading rotation (3, 3): the chassis's yaw only, z along world z."""
    R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
    inv = jax.lax.rsqrt(jnp.maximum(R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0], 1e-12))
    c, s = R[0, 0] * inv, R[1, 0] * inv
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def local_points(cfg: PointConfig, hf, obstacles, chassis_pos, chassis_xmat, key):
    """P_C of one env: (points (n_points, 3) float32 in the vehicle frame, mask (n_points,) bool).

    The vehicle frame is the chassis's, or with ``cfg.frame == "heading"`` its gravity-aligned
    heading frame (`heading_matrix`); everything downstream (crop box, lattice) works in it.

    Jittable; under `jax.vmap` the map + SOR stage walks the batch in chunks of
    ``cfg.env_chunk`` envs and the selection in chunks of ``cfg.select_chunk`` (cache-sized).
    """
    fn = _FNS.get(cfg)
    if fn is None:
        fn = _FNS[cfg] = staged_vmap(
            [(lambda *a: _stage_sor(cfg, *a), cfg.env_chunk), (lambda *a: _stage_select(cfg, *a), cfg.select_chunk)]
        )
    xmat = jnp.asarray(chassis_xmat, jnp.float32)
    if cfg.frame == "heading":
        xmat = heading_matrix(xmat).reshape(xmat.shape)
    return fn(hf, obstacles, jnp.asarray(chassis_pos, jnp.float32), xmat, key)
