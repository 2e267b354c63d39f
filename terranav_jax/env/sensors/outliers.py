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
    # Slot by slot (blocks of slot_points rows): an (S, P, P) own block and an (S, P, (S-1) P)
    # block of the other slots, not the (S P)^2 matrix of every obstacle pair (half the work, the
    # same numbers: each entry is the same `_d2_dense` expression).
    if n_obs > 0:
        n_slots = n_obs // slot_points
        P_slot = P_obs.reshape(n_slots, slot_points, 3)
        v_slot = v_obs.reshape(n_slots, slot_points)
        not_self = ~jnp.eye(slot_points, dtype=bool)
        own_block = jax.vmap(lambda A, v: _d2_dense(A, A, v[None, :] & not_self))(P_slot, v_slot)
        cand, ok = _lattice_stencil(G, oi, oj, valid, obs_rows)
        parts = [own_block.reshape(n_obs, slot_points), _d2(P, obs_rows, cand, ok)]
        if cfg.n_outliers > 0:
            parts.append(_d2_dense(P_obs, P_out, v_out[None, :]))
        d2 = jnp.where(v_obs[:, None], jnp.concatenate(parts, 1), jnp.inf)
        near = _k_smallest(d2, cfg.sor_k)
        if n_slots > 1:
            others = np.array([[t * slot_points + j for t in range(n_slots) if t != s for j in range(slot_points)]
                               for s in range(n_slots)], np.int32)  # (S, (S-1) P), static
            cross = jax.vmap(lambda A, B, v: _d2_dense(A, B, v[None, :]))(P_slot, P_obs[others], v_obs[others])
            cross = jnp.where(v_obs[:, None], cross.reshape(n_obs, -1), jnp.inf)
            near = _merge_smallest(near, _k_smallest(cross, min(CROSS_SLOT_K, cfg.sor_k)))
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
