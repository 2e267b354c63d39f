"""The N points P_C keeps of those that survive outlier removal.

`select_points` (the default): all of them by compaction when at most N survive, else the N
with the largest `sampling_scale`, the spacing at which farthest-point sampling would take
each point of the map's regular layouts. `farthest_point_sampling` is the paper's sampler and
the reference (~N sequential steps over every candidate).
"""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
import numpy as np

if typing.TYPE_CHECKING:
    from terranav_jax.env.sensors.points import PointConfig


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
