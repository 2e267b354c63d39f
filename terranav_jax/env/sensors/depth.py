"""The depth camera's ray caster.

Fast method (``DepthConfig.method == "columns"``)
-------------------------------------------------
1. *Virtual level camera.* Let f_h be the horizontal heading of the optical axis and r_h the
   horizontal right vector. A pixel ray d has forward part a = d.f_h, lateral part b = d.r_h,
   horizontal length rho and slope t = d_z / rho. Roll and pitch only change each pixel's
   (q = b / a, t): q is the tangent of its azimuth relative to the heading.
2. *Azimuth planes.* ``n_columns`` vertical planes through the camera, uniform in q over the
   range of the image's corner rays (for a level camera with ``n_columns == width`` they are
   exactly the image columns). Along a plane's horizontal ray the surface height is piecewise
   linear between crossings of the grid lines x = const, y = const and the cell diagonals. A DDA
   walk visits these breakpoints in order (~93 per plane for 10 m, one exact height each).
   Between two consecutive breakpoints the elevation slope (h(s) - z_cam) / s is monotone, so a
   ray of slope t first meets the profile on the piece that ends at the first breakpoint whose
   *running maximum* of that slope reaches t: a 7-step branchless binary search per pixel, then
   the crossing of the pixel's slope with that exact piece. For a ray lying in the plane that is
   the exact MuJoCo answer.
3. *Per-pixel correction.* A pixel's ray lies within half a plane spacing of its plane.
   ``newton_steps`` triangle-plane solves along the pixel's own ray (4 gathers each) move the
   answer onto the surface exactly wherever the pixel's hit lies on the same triangle.
4. Obstacles are analytic per pixel; the image is the minimum of the terrain and obstacle
   distances, clipped to max_range.

Only where a silhouette passes between a pixel's ray and its plane's (a sliver of a pixel, under
roll/pitch only) can a pixel pick the wrong surface.

Batching and XLA:CPU
--------------------
`render_depth` is a function of ONE world; under `jax.vmap` its custom batching rule runs
`render_depth_batched`, which prepares the small per-env quantities for the whole batch and then
walks the batch in chunks of at most ``DepthConfig.env_chunk`` envs with `lax.map`, which bounds
the per-pixel intermediates (under the project's XLA options a chunk of 256, one chunk for every
training batch, is as fast as 8-32 at 256 envs and faster at 32-128: `batching.py`). The code is also arranged around three XLA:CPU facts: a gathered value
with more than one consumer is emitted as a separate, much slower fusion; values computed
before a loop are materialised once instead of being recomputed inside every fusion that uses
them (hence `fori_loop` for the search and Newton steps); and per-env scalars such as sin/cos
of an obstacle's yaw must be computed outside the pixel loops or they are recomputed per pixel.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from terranav_jax.env.sensors.batching import broadcast_unbatched, map_in_chunks
from terranav_jax.env.sensors.camera import DepthConfig, add_noise, pixel_rays
from terranav_jax.env.sensors.geometry import (
    BIG,
    NO_TERRAIN,
    exact_terrain_ray,
    grid_params,
    obstacle_hit_prepared,
    plane_terrain_ray,
    prepare_obstacles,
    terrain_height,
    terrain_tri,
)
from terranav_jax.env.sensors.reference import march_terrain

NEG = -1.0e30


def _pow2_at_least(n: int) -> int:
    return 1 << max(0, math.ceil(math.log2(max(n, 1))))


def column_entries(hf, max_s: float) -> int:
    """Static bound on the breakpoints (grid lines + diagonals) a horizontal ray crosses."""
    _, _, _, _, icx, icy = grid_params(hf)
    return int(math.ceil(2.0 * max_s * math.sqrt(icx * icx + icy * icy))) + 3


def table_reach(hf, max_range: float) -> float:
    """Horizontal reach of the column tables: max_range plus one cell diagonal. Between two
    breakpoints a plane's profile is one triangle's chord, at most a diagonal long, so the piece
    that holds any hit within max_range is whole in the table (a table cut at max_range itself
    misses hits on the piece that straddles it)."""
    _, _, cx, cy, _, _ = grid_params(hf)
    return max_range + math.hypot(cx, cy)


def column_tables(hf, ox, oy, oz, ebx, eby, max_s: float, n_entries: int, p2: int):
    """Exact surface profiles along horizontal rays (ox, oy) + s (ebx, eby), s <= max_s.

    A DDA walk over the merged breakpoints of the three line families (x = const, y = const,
    cell diagonals): each step takes the nearest next crossing of any family, so the entries
    come out sorted by s without a sort. Returns flat (p2, n_col) tables (row-major, padding
    rows at the end): the running max of the elevation slope (h - oz) / s (+inf padding), s
    (BIG padding) and h.

    XLA:CPU note: the loop emits only (h, s); the running max is a second, cheap scan. Feeding
    the gathered heights to more than one consumer inside the loop makes XLA emit every gather
    as its own (~5x slower) fusion.
    """
    _, _, _, _, icx, icy = grid_params(hf)
    fx0 = (ox + hf.half_x) * icx
    fy0 = (oy + hf.half_y) * icy
    kx = ebx * icx
    ky = eby * icy
    kw = ky - kx

    def first(f0, k):
        small = jnp.abs(k) < 1e-9
        kk = jnp.where(small, 1e-9, k)
        line = jnp.where(k > 0, jnp.floor(f0) + 1.0, jnp.ceil(f0) - 1.0)
        return jnp.where(small, jnp.inf, (line - f0) / kk), jnp.where(small, jnp.inf, 1.0 / jnp.abs(kk))

    sx, dsx = first(fx0, kx)
    sy, dsy = first(fy0, ky)
    sd, dsd = first(fy0 - fx0, kw)

    def body(c, _):
        sx, sy, sd = c
        s = jnp.minimum(jnp.minimum(sx, sy), sd)
        tol = 1e-6 * (1.0 + s)
        sx = jnp.where(sx <= s + tol, sx + dsx, sx)
        sy = jnp.where(sy <= s + tol, sy + dsy, sy)
        sd = jnp.where(sd <= s + tol, sd + dsd, sd)
        return (sx, sy, sd), (terrain_height(hf, ox + s * ebx, oy + s * eby), s)

    _, (h_t, s_t) = jax.lax.scan(body, (sx, sy, sd), None, length=n_entries)
    ok = (s_t <= max_s) & (h_t > NO_TERRAIN)
    g = jnp.where(ok, (h_t - oz) / s_t, NEG)

    def runmax(m, x):
        m = jnp.maximum(m, x)
        return m, m

    _, m_t = jax.lax.scan(runmax, jnp.full(ebx.shape, NEG, jnp.float32), g)
    inr = s_t <= max_s
    m_t = jnp.where(inr, m_t, jnp.inf)
    s_t = jnp.where(inr, s_t, BIG)
    pad = ((0, p2 - n_entries), (0, 0))
    m_tab = jnp.pad(m_t, pad, constant_values=jnp.inf)
    s_tab = jnp.pad(s_t, pad, constant_values=BIG)
    h_tab = jnp.pad(h_t, pad)
    return m_tab.reshape(-1), s_tab.reshape(-1), h_tab.reshape(-1)


# ----------------------------------------------------------------------------- per-env prep
def _corner_dirs(cfg: DepthConfig) -> np.ndarray:
    D = pixel_rays(cfg)
    return np.stack([D[0, 0], D[0, -1], D[-1, 0], D[-1, -1]])


def prepare(cfg: DepthConfig, hf, obstacles, cam_pos, cam_xmat) -> dict:
    """Small per-env quantities of one image (cheap; batched over all envs at once)."""
    R = jnp.asarray(cam_xmat, jnp.float32).reshape(3, 3)
    cam = jnp.asarray(cam_pos, jnp.float32)
    fx, fy = -R[0, 2], -R[1, 2]
    inv = jax.lax.rsqrt(jnp.maximum(fx * fx + fy * fy, 1e-12))
    fhx, fhy = fx * inv, fy * inv
    rhx, rhy = fhy, -fhx
    C = _corner_dirs(cfg)
    cdx = R[0, 0] * C[:, 0] + R[0, 1] * C[:, 1] + R[0, 2] * C[:, 2]
    cdy = R[1, 0] * C[:, 0] + R[1, 1] * C[:, 1] + R[1, 2] * C[:, 2]
    cq = (cdx * rhx + cdy * rhy) / jnp.maximum(cdx * fhx + cdy * fhy, 1e-6)
    qmin = jnp.min(cq)
    span = jnp.maximum(jnp.max(cq) - qmin, 1e-6)
    n_col = cfg.columns
    qb = qmin + span * jnp.linspace(0.0, 1.0, n_col, dtype=jnp.float32)
    nb = jax.lax.rsqrt(1.0 + qb * qb)
    frame = jnp.stack([fhx, fhy, rhx, rhy, qmin, (n_col - 1) / span, terrain_height(hf, cam[0], cam[1])])
    out = {
        "cam": cam,
        "R": R.reshape(9),
        "frame": frame,
        "ebx": (fhx + qb * rhx) * nb,
        "eby": (fhy + qb * rhy) * nb,
    }
    if obstacles is not None:
        out["obs"] = prepare_obstacles(obstacles, cam, cfg.obstacle_kinds)
    return out


def _rays(cfg: DepthConfig, R9):
    D = pixel_rays(cfg)
    Dx, Dy, Dz = (jnp.asarray(D[..., k]) for k in range(3))
    dx = R9[0] * Dx + R9[1] * Dy + R9[2] * Dz
    dy = R9[3] * Dx + R9[4] * Dy + R9[5] * Dz
    dz = R9[6] * Dx + R9[7] * Dy + R9[8] * Dz
    return dx, dy, dz


def _columns_core(cfg: DepthConfig, hf, prep, dx, dy, dz):
    ox, oy, oz = prep["cam"][0], prep["cam"][1], prep["cam"][2]
    fhx, fhy, rhx, rhy, qmin, qscale, h_cam = (prep["frame"][k] for k in range(7))
    n_col = cfg.columns
    reach = table_reach(hf, cfg.max_range)
    n_entries = column_entries(hf, reach)
    p2 = _pow2_at_least(n_entries + 1)
    m_tab, s_tab, h_tab = column_tables(hf, ox, oy, oz, prep["ebx"], prep["eby"], reach, n_entries, p2)
    # pixel (q, t) and its plane
    a = jnp.maximum(dx * fhx + dy * fhy, 1e-6)
    b = dx * rhx + dy * rhy
    irho = jax.lax.rsqrt(a * a + b * b)
    t = dz * irho
    col = jnp.clip(jnp.round((b / a - qmin) * qscale), 0, n_col - 1).astype(jnp.int32)

    # Branchless binary search for the first entry whose running max reaches t.
    def search(k, pos):
        step = jnp.right_shift(p2 // 2, k)
        cand = m_tab.at[(pos + (step - 1)) * n_col + col].get(mode="promise_in_bounds")
        return jnp.where(cand < t, pos + step, pos)

    pos = jax.lax.fori_loop(0, int(math.log2(p2)), search, jnp.zeros(jnp.shape(dx), jnp.int32))
    i1 = pos * n_col + col
    s1 = s_tab.at[i1].get(mode="promise_in_bounds")
    h1 = h_tab.at[i1].get(mode="promise_in_bounds")
    has_prev = pos > 0
    i0 = jnp.maximum(i1 - n_col, 0)
    s0 = jnp.where(has_prev, s_tab.at[i0].get(mode="promise_in_bounds"), 0.0)
    h0 = jnp.where(has_prev, h_tab.at[i0].get(mode="promise_in_bounds"), h_cam)
    # crossing of the pixel's slope with the plane's exact profile piece [s0, s1]
    f0 = oz + t * s0 - h0
    f1 = oz + t * s1 - h1
    den = f0 - f1
    s = jnp.clip(s0 + f0 * (s1 - s0) / jnp.where(den > 1e-12, den, 1e-12), s0, s1)
    s = jnp.where(s1 < BIG, s, BIG)
    if cfg.newton_steps > 0:
        cell = hf.cell[0]
        lo = s0 - cell
        hi = s1 + cell
        ex = dx * irho
        ey = dy * irho

        def newton(_, s):
            h, gx, gy, _ = terrain_tri(hf, ox + s * ex, oy + s * ey)
            d = t - (gx * ex + gy * ey)
            d = jnp.where(jnp.abs(d) < 1e-9, -1e-9, d)
            s_new = jnp.clip(s - (oz + t * s - h) / d, lo, hi)
            return jnp.where(s < 0.5 * BIG, s_new, s)

        s = jax.lax.fori_loop(0, cfg.newton_steps, newton, s)
    # s is a loop output here: the final test reads it, not the gathers (see module doc)
    return jnp.where(s * irho <= cfg.max_range, s * irho, BIG)


def run_once(fn, token):
    """fn() evaluated inside a while loop whose trip count (``token``, a runtime int32 that is 1)
    XLA cannot see: its result is materialised instead of fused into its consumers.

    XLA:CPU workaround. Elementwise work that is fused into a fusion containing gathers runs
    as scalar code; the obstacle intersections are ~4x cheaper in a vectorised fusion of their
    own. (optimization_barrier does not survive to fusion on CPU, and a fori_loop of one trip is
    inlined.) ``token`` must be unbatched under vmap, or the loop gets batched selects.
    """
    out_shape = jax.eval_shape(fn)
    init = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), out_shape)
    return jax.lax.while_loop(lambda c: c[0] < token, lambda c: (c[0] + 1, fn()), (jnp.int32(0), init))[1]


def _token(cam_pos):
    # 1 at runtime (2 for a NaN camera: harmless), but not a compile-time constant
    p = jnp.reshape(cam_pos, (-1,))[0]
    return 1 + (p != p).astype(jnp.int32)


def terrain_distance(cfg: DepthConfig, hf, prep, dx, dy, dz):
    """Ray distance to the terrain of every pixel (BIG where there is no hit), by the config's
    method (`camera.DepthConfig`)."""
    ox, oy, oz = prep["cam"][0], prep["cam"][1], prep["cam"][2]
    if cfg.method == "columns":
        return _columns_core(cfg, hf, prep, dx, dy, dz)
    if cfg.method == "plane":
        return plane_terrain_ray(hf, ox, oy, oz, dx, dy, dz, cfg.max_range)
    if cfg.method == "reference":
        return march_terrain(hf, ox, oy, oz, dx, dy, dz, cfg.max_range, cfg.ref_steps, cfg.ref_bisections)
    return exact_terrain_ray(hf, ox, oy, oz, dx, dy, dz, cfg.max_range)


def _core(cfg: DepthConfig, hf, prep, token):
    """(H, W) depth of one prepared image (no noise)."""
    dx, dy, dz = _rays(cfg, prep["R"])
    lam = terrain_distance(cfg, hf, prep, dx, dy, dz)
    if "obs" in prep:
        lam_obs = run_once(lambda: obstacle_hit_prepared(prep["obs"], *_rays(cfg, prep["R"]), cfg.obstacle_kinds), token)
        lam = jnp.minimum(lam, lam_obs)
    return jnp.minimum(lam, cfg.max_range).astype(jnp.float32)


def render_depth_batched(cfg: DepthConfig, hf, obstacles, cam_pos, cam_xmat):
    """(N, H, W) depth for N worlds (leading batch axis on every argument), chunked."""
    prep = jax.vmap(lambda h, o, p, r: prepare(cfg, h, o, p, r))(hf, obstacles, cam_pos, cam_xmat)
    token = _token(cam_pos)
    return map_in_chunks(lambda h, p: _core(cfg, h, p, token), (hf, prep), cfg.env_chunk)


@functools.lru_cache(maxsize=64)
def _batched_fn(cfg: DepthConfig):
    @custom_vmap
    def depth_fn(hf, obstacles, cam_pos, cam_xmat):
        return _core(cfg, hf, prepare(cfg, hf, obstacles, cam_pos, cam_xmat), _token(cam_pos))

    @depth_fn.def_vmap
    def _rule(axis_size, in_batched, hf, obstacles, cam_pos, cam_xmat):
        args = broadcast_unbatched([hf, obstacles, cam_pos, cam_xmat], in_batched, axis_size)
        return render_depth_batched(cfg, *args), True

    return depth_fn


def render_depth(cfg: DepthConfig, hf, obstacles, cam_pos, cam_xmat, key=None):
    """(H, W) float32 depth image (ray distance, metres, clipped to max_range) of one world.

    cam_pos (3,), cam_xmat (3, 3) world-from-camera rotation in MuJoCo's camera convention (its
    columns are the camera's x, y, z axes), e.g. `camera_pose(chassis_pos, chassis_xmat)`.
    ``obstacles`` may be None. ``key`` is used only when the config's noise model is on.
    Jittable; under `jax.vmap` it batches itself in cache-sized chunks (module doc).
    """
    cam_pos = jnp.asarray(cam_pos, jnp.float32)
    cam_xmat = jnp.asarray(cam_xmat, jnp.float32).reshape(3, 3)
    depth = _batched_fn(cfg)(hf, obstacles, cam_pos, cam_xmat)
    return add_noise(depth, cfg, key)
