"""Statistical outlier removal of the local point cloud (PCL's StatisticalOutlierRemoval).

For each valid point the mean distance to its ``sor_k`` nearest valid neighbours; a point is
dropped when that exceeds mean + ``sor_alpha`` * std over the valid points. `sor_mask` finds
the neighbours by brute force (any point set); `sor_mask_lattice` follows the layout of the
map's points (`points.map_points`: a terrain lattice, rings on solids, outliers) and compares
each point with a few dozen candidates instead of all C, with the brute-force verdict except
where two solids nearly touch (tests state the share that differs).
"""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
import numpy as np

if typing.TYPE_CHECKING:
    from terranav_jax.env.sensors.points import PointConfig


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


def _smallest_of_columns(cols, k: int):
    """The k smallest DISTINCT values of each row (ascending, k arrays (Q,), inf where fewer),
    streamed over columns given as a list of (Q,) arrays: one insertion pass that XLA fuses into
    a single loop, no (Q, S) matrix and no k passes over it. The same numbers as `_k_smallest`
    of the stacked columns (exactly tied values count once there too)."""
    best = [jnp.full(cols[0].shape, jnp.inf, jnp.float32) for _ in range(k)]
    for x in cols:
        for i in range(k):
            lo = jnp.minimum(best[i], x)
            x = jnp.where(x == best[i], jnp.inf, jnp.maximum(best[i], x))
            best[i] = lo
    return best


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


def _split(cfg: PointConfig, C: int):
    """Row counts of the map's layout: (lattice, obstacle, outlier) rows of a C-point cloud."""
    n_lat = cfg.grid * cfg.grid
    return n_lat, C - n_lat - cfg.n_outliers, cfg.n_outliers


def _wall_candidates(cfg: PointConfig, P, valid, lat_i, lat_j):
    """Obstacle candidates of each lattice point (L, 9 WALL_CAP): the lowest WALL_CAP obstacle
    points of each cell within +-WALL_STENCIL, as squared distances (inf where none). Each
    cell's lowest points come from WALL_CAP rounds of segment minima (lowest z, then lowest
    row among equal z), not from sorting the obstacle points."""
    G = cfg.grid
    n_lat, n_obs, _ = _split(cfg, P.shape[0])
    own = jnp.arange(P.shape[0], dtype=jnp.int32)
    li, lj = own[:n_lat] % G, own[:n_lat] // G  # a lattice point's own cell
    oi, oj = lat_i[n_lat:n_lat + n_obs], lat_j[n_lat:n_lat + n_obs]
    in_grid = (oi >= 0) & (oi < G) & (oj >= 0) & (oj < G) & valid[n_lat:n_lat + n_obs]
    cell = jnp.where(in_grid, oj * G + oi, n_lat)  # off-grid / invalid points: a dump cell
    z = P[n_lat:n_lat + n_obs, 2]
    rows = jnp.arange(n_obs, dtype=jnp.int32)
    taken = jnp.zeros((n_obs,), bool)
    lowest = []  # per round: (n_lat + 1,) row of each cell's next-lowest point (n_obs: none)
    for _ in range(WALL_CAP):
        zc = jnp.where(taken, jnp.inf, z)
        z_min = jax.ops.segment_min(zc, cell, num_segments=n_lat + 1)
        first = jax.ops.segment_min(jnp.where((zc == z_min[cell]) & ~taken, rows, n_obs), cell,
                                    num_segments=n_lat + 1)
        lowest.append(first)
        taken = taken | (rows == first[cell])
    offs = np.array([(di, dj) for dj in range(-WALL_STENCIL, WALL_STENCIL + 1)
                     for di in range(-WALL_STENCIL, WALL_STENCIL + 1)], np.int32)
    ci, cj = li[:, None] + offs[None, :, 0], lj[:, None] + offs[None, :, 1]
    inside = (ci >= 0) & (ci < G) & (cj >= 0) & (cj < G)
    c = jnp.clip(cj, 0, G - 1) * G + jnp.clip(ci, 0, G - 1)  # (L, 9)
    slot = jnp.stack([low[c] for low in lowest], -1)  # (L, 9, cap) obstacle rows, n_obs: none
    w_ok = (inside[:, :, None] & (slot < n_obs)).reshape(n_lat, -1)
    w_cand = (n_lat + jnp.minimum(slot, n_obs - 1)).reshape(n_lat, -1)
    return _d2(P, own[:n_lat], w_cand, w_ok)


def _lattice_md(cfg: PointConfig, P, valid, lat_i, lat_j, walls: bool):
    """Mean k-NN distance of the lattice points: the lattice within +-STENCIL cells, the
    obstacle points of `_wall_candidates` (only if ``walls``: without valid obstacle points
    they are all inf and change nothing) and every outlier; streamed column by column."""
    n_lat, n_obs, n_out = _split(cfg, P.shape[0])
    v_lat = valid[:n_lat]
    slabs = _lattice_slabs(cfg.grid, P[:n_lat], v_lat)
    cols = [slabs[:, c] for c in range(slabs.shape[1])]
    if walls and n_obs > 0:
        w = _wall_candidates(cfg, P, valid, lat_i, lat_j)
        cols += [w[:, c] for c in range(w.shape[1])]
    if n_out > 0:
        o = _d2_dense(P[:n_lat], P[n_lat + n_obs:], valid[n_lat + n_obs:][None, :])
        cols += [o[:, c] for c in range(o.shape[1])]
    cols = [jnp.where(v_lat, c, jnp.inf) for c in cols]
    k = min(cfg.sor_k, len(cols))
    acc = jnp.zeros((n_lat,), jnp.float32)
    for m in _smallest_of_columns(cols, k):
        acc = acc + jnp.sqrt(m)
    return acc / k


def _obstacle_near(cfg: PointConfig, P, valid, lat_i, lat_j, slot_points: int):
    """The sor_k smallest squared distances (ascending, sor_k arrays (n_obs,)) of each obstacle
    point to the points of its own slot, the lattice within +-STENCIL cells of its own cell and
    the outliers. Slot by slot: an (S, P, P) block, not the (S P)^2 matrix of every pair."""
    n_lat, n_obs, n_out = _split(cfg, P.shape[0])
    own = jnp.arange(P.shape[0], dtype=jnp.int32)
    obs_rows = own[n_lat:n_lat + n_obs]
    P_obs, v_obs = P[n_lat:n_lat + n_obs], valid[n_lat:n_lat + n_obs]
    n_slots = n_obs // slot_points
    P_slot = P_obs.reshape(n_slots, slot_points, 3)
    v_slot = v_obs.reshape(n_slots, slot_points)
    not_self = ~jnp.eye(slot_points, dtype=bool)
    own_block = jax.vmap(lambda A, v: _d2_dense(A, A, v[None, :] & not_self))(P_slot, v_slot)
    cand, ok = _lattice_stencil(cfg.grid, lat_i[n_lat:n_lat + n_obs], lat_j[n_lat:n_lat + n_obs], valid, obs_rows)
    parts = [own_block.reshape(n_obs, slot_points), _d2(P, obs_rows, cand, ok)]
    if n_out > 0:
        parts.append(_d2_dense(P_obs, P[n_lat + n_obs:], valid[n_lat + n_obs:][None, :]))
    return _k_smallest(jnp.where(v_obs[:, None], jnp.concatenate(parts, 1), jnp.inf), cfg.sor_k)


def _cross_near(cfg: PointConfig, P, valid, slot_points: int):
    """The CROSS_SLOT_K smallest squared distances (ascending) of each obstacle point to the
    points of the other slots: (S, P, (S-1) P) blocks."""
    n_lat, n_obs, _ = _split(cfg, P.shape[0])
    P_obs, v_obs = P[n_lat:n_lat + n_obs], valid[n_lat:n_lat + n_obs]
    n_slots = n_obs // slot_points
    others = np.array([[t * slot_points + j for t in range(n_slots) if t != s for j in range(slot_points)]
                       for s in range(n_slots)], np.int32)  # (S, (S-1) P), static
    cross = jax.vmap(lambda A, B, v: _d2_dense(A, B, v[None, :]))(
        P_obs.reshape(n_slots, slot_points, 3), P_obs[others], v_obs[others])
    cross = jnp.where(v_obs[:, None], cross.reshape(n_obs, -1), jnp.inf)
    return _k_smallest(cross, min(CROSS_SLOT_K, cfg.sor_k))


def _cross_bound(cfg: PointConfig, P, valid, slot_points: int):
    """(n_obs,) a lower bound of each obstacle point's squared distance to every point of the
    other slots: its squared distance to their valid points' bounding boxes (inf: none)."""
    n_lat, n_obs, _ = _split(cfg, P.shape[0])
    n_slots = n_obs // slot_points
    P_slot = P[n_lat:n_lat + n_obs].reshape(n_slots, slot_points, 3)
    v_slot = valid[n_lat:n_lat + n_obs].reshape(n_slots, slot_points, 1)
    lo = jnp.min(jnp.where(v_slot, P_slot, jnp.inf), 1)  # (S, 3)
    hi = jnp.max(jnp.where(v_slot, P_slot, -jnp.inf), 1)
    gap = jnp.maximum(jnp.maximum(lo[None, None] - P_slot[:, :, None], P_slot[:, :, None] - hi[None, None]), 0.0)
    d2 = jnp.sum(gap * gap, -1)  # (S, P, S): to every slot's box
    d2 = jnp.where(np.eye(n_slots, dtype=bool)[:, None, :], jnp.inf, d2)  # not its own
    return jnp.min(d2, -1).reshape(n_obs)


# Skipping the other slots' points needs each point's bound to beat its k-th nearest by this
# much (m^2): more than the rounding of the squared distances (~1e-5 m^2 within the box).
CROSS_SKIP_MARGIN = 1e-3


def _outlier_md(cfg: PointConfig, P, valid):
    """Mean k-NN distance of the outliers: brute force against every point (they are few)."""
    n_lat, n_obs, n_out = _split(cfg, P.shape[0])
    own = jnp.arange(P.shape[0], dtype=jnp.int32)
    ok = valid[n_lat + n_obs:, None] & valid[None, :] & (own[n_lat + n_obs:, None] != own[None, :])
    return _mean_knn(cfg, _d2_dense(P[n_lat + n_obs:], P, ok))


def mean_knn_structured(cfg: PointConfig, P, valid, lat_i, lat_j, slot_points: int, skip: bool = True,
                        return_skips: bool = False):
    """Mean k-NN distance of every point of a BATCH of clouds (B, C, 3), searching only where its
    neighbours can be.

    Rows of each cloud: the G x G terrain lattice (row-major), then the points of the sampled
    obstacle slots, then the outliers (see `map_points`). Candidates per query:

    * lattice point: the lattice points within +-STENCIL cells; the obstacle points in the
      cells within +-WALL_STENCIL, the lowest WALL_CAP per cell (a wall stacks its rings in
      one cell; the lowest are nearest the ground); every outlier;
    * obstacle point: every point of its own slot, the lattice points within +-STENCIL cells
      of its own cell, every outlier, and the CROSS_SLOT_K nearest points of the other slots
      (exact unless more of a point's k nearest lie on other solids);
    * outlier: every point (they are few and far from everything).

    With ``skip`` (the default) the batch leaves out the work that cannot change its numbers:
    every obstacle query and lattice-to-obstacle candidate when no cloud of the batch has a valid
    obstacle point (in most steps no solid is in the crop box), and the other slots' points when
    each obstacle point's bounding-box distance to them (`_cross_bound`) exceeds its k-th nearest
    so far (solids rarely nearly touch). The same numbers either way (test); the decisions are
    per batch, so under `staged_vmap` per chunk of envs. ``return_skips``: also return what the
    batch computed, {"obstacles": any obstacle query, "cross": the other slots' points} (bools).
    """
    n_lat, n_obs, n_out = _split(cfg, P.shape[1])
    B = P.shape[0]
    per_env = lambda f, *a: jax.vmap(lambda P, v, i, j: f(cfg, P, v, i, j, *a))(P, valid, lat_i, lat_j)  # noqa: E731
    v_obs = valid[:, n_lat:n_lat + n_obs]
    any_obs = jnp.any(v_obs) if skip else jnp.bool_(True)
    md = [jax.lax.cond(any_obs, lambda: per_env(_lattice_md, True), lambda: per_env(_lattice_md, False))
          if n_obs > 0 else per_env(_lattice_md, False)]
    if n_obs > 0:
        n_slots = n_obs // slot_points

        def obstacles():
            near, needed = per_env(_obstacle_near, slot_points), jnp.bool_(n_slots > 1)
            if n_slots > 1:
                def with_cross(near):
                    cross = jax.vmap(lambda P, v: _cross_near(cfg, P, v, slot_points))(P, valid)
                    return _merge_smallest(near, cross)

                if skip:
                    bound = jax.vmap(lambda P, v: _cross_bound(cfg, P, v, slot_points))(P, valid)
                    beaten = jnp.isinf(bound) | (bound > near[-1] + CROSS_SKIP_MARGIN)
                    needed = jnp.any(v_obs & ~beaten)
                    near = jax.lax.cond(needed, with_cross, lambda near: list(near), near)
                else:
                    near = with_cross(near)
            return jnp.mean(jnp.sqrt(jnp.stack(near, 0)), 0), needed

        md_obs, cross = jax.lax.cond(any_obs, obstacles,
                                     lambda: (jnp.full((B, n_obs), jnp.inf, jnp.float32), jnp.bool_(False)))
        md.append(md_obs)
    else:
        cross = jnp.bool_(False)
    if n_out > 0:
        md.append(jax.vmap(lambda P, v: _outlier_md(cfg, P, v))(P, valid))
    md = jnp.concatenate(md, 1)
    return (md, {"obstacles": any_obs & (n_obs > 0), "cross": cross}) if return_skips else md


def _mean_knn_structured(cfg: PointConfig, P, valid, lat_i, lat_j, slot_points: int):
    """`mean_knn_structured` of one cloud (C, 3)."""
    return mean_knn_structured(cfg, P[None], valid[None], lat_i[None], lat_j[None], slot_points)[0]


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
