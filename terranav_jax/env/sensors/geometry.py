"""Shared ray geometry: the exact MuJoCo height-field surface and analytic obstacles.

Everything here works elementwise on arrays of any (equal, broadcastable) shape and on ONE
unbatched world (`HeightField` with ``z`` of shape (nrow, ncol), `Obstacles` with K slots);
batch with `jax.vmap`. The code is written as unrolled scalar arithmetic on purpose: on XLA:CPU
that fuses into one loop, where small einsums / 4-wide gathers do not.

Surface (see `terranav_jax.env.world`): vertex (r, c) sits at
``x = -half_x + c * cell_x``, ``y = -half_y + r * cell_y``, ``z = hf.z[r, c]``; cell (r, c) is
split along the diagonal (r, c)-(r+1, c+1). Outside the field there is no terrain (MuJoCo's
height-field prism ends at its border): `terrain_height` returns `NO_TERRAIN` there.
"""

from __future__ import annotations

import jax.numpy as jnp

from terranav_jax.env.world import BOX, HeightField, Obstacles

NO_TERRAIN = -1.0e4  # height reported outside the field (far below anything)
BIG = 1.0e9  # "no hit" distance


def grid_params(hf: HeightField):
    """Static grid constants: (nrow, ncol, cell_x, cell_y, inv_cell_x, inv_cell_y)."""
    nrow, ncol = hf.z.shape[-2:]
    cx = 2.0 * hf.half_x / (ncol - 1)
    cy = 2.0 * hf.half_y / (nrow - 1)
    return nrow, ncol, cx, cy, 1.0 / cx, 1.0 / cy


def _take(flat, idx):
    return flat.at[idx].get(mode="promise_in_bounds")


def terrain_tri(hf: HeightField, x, y):
    """Height and triangle-plane gradient of the exact surface at world (x, y).

    Returns (h, dhdx, dhdy, inside). ``h`` is NO_TERRAIN outside the field. Four scalar gathers.
    """
    nrow, ncol, cx, cy, icx, icy = grid_params(hf)
    fx = (x + hf.half_x) * icx
    fy = (y + hf.half_y) * icy
    inside = (fx >= 0.0) & (fx <= ncol - 1) & (fy >= 0.0) & (fy <= nrow - 1)
    fxc = jnp.clip(fx, 0.0, ncol - 1 - 1e-4)
    fyc = jnp.clip(fy, 0.0, nrow - 1 - 1e-4)
    c = fxc.astype(jnp.int32)  # floor (fxc >= 0)
    r = fyc.astype(jnp.int32)
    u = fxc - c
    v = fyc - r
    flat = hf.z.reshape(-1)
    i00 = r * ncol + c
    z00 = _take(flat, i00)
    z01 = _take(flat, i00 + 1)
    z10 = _take(flat, i00 + ncol)
    z11 = _take(flat, i00 + ncol + 1)
    low = u >= v  # triangle (r,c), (r,c+1), (r+1,c+1)
    gu = jnp.where(low, z01 - z00, z11 - z10)
    gv = jnp.where(low, z11 - z01, z10 - z00)
    h = z00 + u * gu + v * gv
    h = jnp.where(inside, h, NO_TERRAIN)
    return h, gu * icx, gv * icy, inside


def terrain_height(hf: HeightField, x, y):
    return terrain_tri(hf, x, y)[0]


# ----------------------------------------------------------------------------- obstacles
def obstacle_hit(obs: Obstacles, ox, oy, oz, dx, dy, dz, *, normals: bool = False):
    """Nearest analytic hit (ray parameter lam >= 0) of rays o + lam * d with all active slots.

    Cylinders are vertical (radius size[0], half height size[2]); boxes are yawed about +z
    (half sizes size). Returns lam (BIG where nothing is hit) and, if ``normals``, also the
    outward unit normal (nx, ny, nz) and the slot index of the hit (-1 if none). Rays that start
    inside a solid ignore it (as MuJoCo does not guarantee anything there). The slot loop is
    unrolled: K is static.
    """
    k_slots = obs.pos.shape[0]
    best = jnp.full(jnp.broadcast_shapes(jnp.shape(ox), jnp.shape(dx)), BIG, jnp.float32)
    if normals:
        nx = jnp.zeros_like(best)
        ny = jnp.zeros_like(best)
        nz = jnp.zeros_like(best)
        sid = jnp.full(best.shape, -1, jnp.int32)
    for k in range(k_slots):
        px, py, pz = obs.pos[k, 0], obs.pos[k, 1], obs.pos[k, 2]
        sx, sy, sz = obs.size[k, 0], obs.size[k, 1], obs.size[k, 2]
        is_box = obs.kind[k] == BOX
        active = obs.active[k]
        # vertical slab (shared)
        rz = oz - pz
        inv_dz = 1.0 / jnp.where(jnp.abs(dz) < 1e-9, 1e-9, dz)
        tz0 = (-sz - rz) * inv_dz
        tz1 = (sz - rz) * inv_dz
        tz_in = jnp.minimum(tz0, tz1)
        tz_out = jnp.maximum(tz0, tz1)
        # cylinder: horizontal circle
        rx = ox - px
        ry = oy - py
        qa = dx * dx + dy * dy
        qb = dx * rx + dy * ry
        qc = rx * rx + ry * ry - sx * sx
        disc = qb * qb - qa * qc
        sq = jnp.sqrt(jnp.maximum(disc, 0.0))
        inv_qa = 1.0 / jnp.maximum(qa, 1e-12)
        tc_in = (-qb - sq) * inv_qa
        tc_out = (-qb + sq) * inv_qa
        c_ok = disc > 0.0
        # box: slabs in the yawed frame
        cyaw = jnp.cos(obs.yaw[k])
        syaw = jnp.sin(obs.yaw[k])
        lx = cyaw * rx + syaw * ry
        ly = -syaw * rx + cyaw * ry
        ldx = cyaw * dx + syaw * dy
        ldy = -syaw * dx + cyaw * dy
        ilx = 1.0 / jnp.where(jnp.abs(ldx) < 1e-9, 1e-9, ldx)
        ily = 1.0 / jnp.where(jnp.abs(ldy) < 1e-9, 1e-9, ldy)
        tx0 = (-sx - lx) * ilx
        tx1 = (sx - lx) * ilx
        ty0 = (-sy - ly) * ily
        ty1 = (sy - ly) * ily
        tbx_in = jnp.minimum(tx0, tx1)
        tby_in = jnp.minimum(ty0, ty1)
        tb_in = jnp.maximum(tbx_in, tby_in)
        tb_out = jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1))
        h_in = jnp.where(is_box, tb_in, tc_in)
        h_out = jnp.where(is_box, tb_out, tc_out)
        h_ok = jnp.where(is_box, True, c_ok)
        t_in = jnp.maximum(h_in, tz_in)
        t_out = jnp.minimum(h_out, tz_out)
        hit = active & h_ok & (t_in <= t_out) & (t_in >= 0.0) & (t_in < best)
        if normals:
            side = h_in >= tz_in  # entered through the side wall
            # cylinder side normal: radial at the hit point; box side: the slab that entered
            hx = rx + t_in * dx
            hy = ry + t_in * dy
            ir = 1.0 / jnp.maximum(jnp.sqrt(hx * hx + hy * hy), 1e-9)
            bx_side = tbx_in >= tby_in
            bnx_l = jnp.where(bx_side, -jnp.sign(ldx), 0.0)
            bny_l = jnp.where(bx_side, 0.0, -jnp.sign(ldy))
            snx = jnp.where(is_box, cyaw * bnx_l - syaw * bny_l, hx * ir)
            sny = jnp.where(is_box, syaw * bnx_l + cyaw * bny_l, hy * ir)
            cnx = jnp.where(side, snx, 0.0)
            cny = jnp.where(side, sny, 0.0)
            cnz = jnp.where(side, 0.0, -jnp.sign(dz))
            nx = jnp.where(hit, cnx, nx)
            ny = jnp.where(hit, cny, ny)
            nz = jnp.where(hit, cnz, nz)
            sid = jnp.where(hit, k, sid)
        best = jnp.where(hit, t_in, best)
    if normals:
        return best, (nx, ny, nz), sid
    return best


def inside_obstacles(obs: Obstacles, x, y, z, margin=0.0):
    """True where world point (x, y, z) lies inside (or within ``margin`` of) an active solid."""
    out = jnp.zeros(jnp.broadcast_shapes(jnp.shape(x), jnp.shape(z)), bool)
    for k in range(obs.pos.shape[0]):
        rx = x - obs.pos[k, 0]
        ry = y - obs.pos[k, 1]
        rz = z - obs.pos[k, 2]
        sx, sy, sz = obs.size[k, 0] + margin, obs.size[k, 1] + margin, obs.size[k, 2] + margin
        c, s = jnp.cos(obs.yaw[k]), jnp.sin(obs.yaw[k])
        lx = c * rx + s * ry
        ly = -s * rx + c * ry
        in_box = (jnp.abs(lx) <= sx) & (jnp.abs(ly) <= sy)
        in_cyl = rx * rx + ry * ry <= sx * sx
        inside = jnp.where(obs.kind[k] == BOX, in_box, in_cyl) & (jnp.abs(rz) <= sz)
        out = out | (inside & obs.active[k])
    return out


# ----------------------------------------------------------------------------- exact walk
def _family_lengths(hf: HeightField, max_dist: float):
    _, _, cx, cy, icx, icy = grid_params(hf)
    import math

    lx = int(math.floor(max_dist * icx)) + 2
    ly = int(math.floor(max_dist * icy)) + 2
    ld = int(math.floor(max_dist * math.sqrt(icx * icx + icy * icy))) + 2
    return lx, ly, ld


def grid_crossings(hf: HeightField, ox, oy, ex, ey, max_s: float):
    """Breakpoints of the surface profile along horizontal rays (ox, oy) + s * (ex, ey).

    (ex, ey) must be a unit horizontal direction; s is the horizontal distance. Along such a
    ray the surface height is linear between consecutive crossings of the grid lines x = const,
    y = const and of the cell diagonals (fy - fx = const, in index units). Returns three
    families, each sorted by s: a tuple of (s, h) pairs with trailing axis L_family; invalid
    entries (outside the field, beyond max_s, or no crossing) have s = BIG and h = NO_TERRAIN.
    ox, oy, ex, ey broadcast against each other; the family axis is appended last.
    """
    nrow, ncol, cx, cy, icx, icy = grid_params(hf)
    lx, ly, ld = _family_lengths(hf, max_s)
    flat = hf.z.reshape(-1)
    ox, oy, ex, ey = (jnp.asarray(a, jnp.float32)[..., None] for a in (ox, oy, ex, ey))
    fx0 = (ox + hf.half_x) * icx
    fy0 = (oy + hf.half_y) * icy
    kx = ex * icx  # index units per metre
    ky = ey * icy

    def line_family(f0, k, g0, kg, n, n_lines, n_other, along_x):
        i = jnp.arange(n, dtype=jnp.float32)
        pos = k > 0
        first = jnp.where(pos, jnp.floor(f0) + 1.0, jnp.ceil(f0) - 1.0)
        line = jnp.where(pos, first + i, first - i)
        kk = jnp.where(jnp.abs(k) < 1e-9, 1e-9, k)
        s = (line - f0) / kk
        g = g0 + s * kg  # the other index coordinate at the crossing
        ok = (jnp.abs(k) >= 1e-9) & (line >= 0) & (line <= n_lines - 1) & (g >= 0) & (g <= n_other - 1) & (s <= max_s) & (s > 0)
        gi = jnp.clip(g, 0.0, n_other - 1 - 1e-4)
        gr = gi.astype(jnp.int32)
        t = gi - gr
        li = jnp.clip(line, 0, n_lines - 1).astype(jnp.int32)
        if along_x:  # line is a column c; the edge runs along rows
            i0 = gr * ncol + li
            i1 = i0 + ncol
        else:  # line is a row r; the edge runs along columns
            i0 = li * ncol + gr
            i1 = i0 + 1
        h = _take(flat, i0) * (1.0 - t) + _take(flat, i1) * t
        return jnp.where(ok, s, BIG), jnp.where(ok, h, NO_TERRAIN)

    sx_, hx_ = line_family(fx0, kx, fy0, ky, lx, ncol, nrow, True)
    sy_, hy_ = line_family(fy0, ky, fx0, kx, ly, nrow, ncol, False)
    # diagonals: w = fy - fx integer
    w0 = fy0 - fx0
    kw = ky - kx
    i = jnp.arange(ld, dtype=jnp.float32)
    pos = kw > 0
    first = jnp.where(pos, jnp.floor(w0) + 1.0, jnp.ceil(w0) - 1.0)
    m = jnp.where(pos, first + i, first - i)
    kwe = jnp.where(jnp.abs(kw) < 1e-9, 1e-9, kw)
    s = (m - w0) / kwe
    fx = fx0 + s * kx
    ok = (jnp.abs(kw) >= 1e-9) & (fx >= 0) & (fx <= ncol - 1) & (fx + m >= 0) & (fx + m <= nrow - 1) & (s <= max_s) & (s > 0)
    fxc = jnp.clip(fx, 0.0, ncol - 1 - 1e-4)
    c = fxc.astype(jnp.int32)
    t = fxc - c
    r = jnp.clip(c + m.astype(jnp.int32), 0, nrow - 2)
    i0 = r * ncol + c
    h = _take(flat, i0) * (1.0 - t) + _take(flat, jnp.minimum(i0 + ncol + 1, flat.shape[0] - 1)) * t
    sd_, hd_ = jnp.where(ok, s, BIG), jnp.where(ok, h, NO_TERRAIN)
    return (sx_, hx_), (sy_, hy_), (sd_, hd_)


def plane_terrain_ray(hf: HeightField, ox, oy, oz, dx, dy, dz, max_range: float):
    """First hit of unit rays with a FLAT field (every vertex at the height of z[0, 0]).

    On such a field MuJoCo's surface is the plane z = z[0, 0] over the field's rectangle, so a
    ray's hit is one division: exact there and ~100x cheaper than a walk over the grid. A hit
    outside the rectangle is a miss (the ray left the field above the surface). Only valid
    when the field is flat; the env uses it for scenarios without relief
    (`scenario.has_flat_terrain`). Returns BIG where there is no hit within max_range.
    """
    h = hf.z[0, 0]
    down = dz < -1e-9
    lam = (h - oz) / jnp.where(down, dz, -1.0)
    x, y = ox + lam * dx, oy + lam * dy
    hit = down & (lam >= 0.0) & (lam <= max_range) & (jnp.abs(x) <= hf.half_x) & (jnp.abs(y) <= hf.half_y)
    return jnp.where(hit, lam, BIG)


def exact_terrain_ray(hf: HeightField, ox, oy, oz, dx, dy, dz, max_range: float):
    """Exact first hit (ray distance) of unit rays with the surface, by the breakpoint walk.

    The height along a ray is piecewise linear between grid-line and diagonal crossings, so the
    first crossing lies on the piece that ends at the first breakpoint below the ray (found
    without sorting: a min over all breakpoints) and starts at the last breakpoint before it.
    Costs ~2 gathers per breakpoint (~110 breakpoints per 10 m): exact but not fast; used for
    the laser, the points' checks and as a test oracle. Returns BIG where there is no hit.
    """
    rho = jnp.sqrt(dx * dx + dy * dy)
    irho = 1.0 / jnp.maximum(rho, 1e-9)
    ex, ey = dx * irho, dy * irho
    slope = dz * irho  # dz per horizontal metre
    fams = grid_crossings(hf, ox, oy, ex, ey, max_range)
    s_all = jnp.concatenate([f[0] for f in fams], -1)
    h_all = jnp.concatenate([f[1] for f in fams], -1)
    s_max = max_range * rho  # horizontal reach
    s_all = jnp.where(s_all <= s_max[..., None], s_all, BIG)
    below = oz[..., None] + slope[..., None] * s_all <= h_all
    s_b = jnp.min(jnp.where(below, s_all, BIG), -1)
    # end point of the ray (inside the last piece)
    ex_x, ex_y = ox + s_max * ex, oy + s_max * ey
    h_end = terrain_height(hf, ex_x, ex_y)
    end_below = oz + slope * s_max <= h_end
    s_b = jnp.where((s_b >= BIG) & end_below, s_max, s_b)
    s_a = jnp.max(jnp.where(s_all < s_b[..., None], s_all, 0.0), -1)
    # solve on the piece [s_a, s_b] with the triangle at its midpoint
    sm = 0.5 * (s_a + s_b)
    h, gx, gy, _ = terrain_tri(hf, ox + sm * ex, oy + sm * ey)
    gs = gx * ex + gy * ey
    f = oz + slope * sm - h
    s_hit = sm - f / jnp.where(jnp.abs(slope - gs) < 1e-12, 1e-12, slope - gs)
    s_hit = jnp.clip(s_hit, s_a, s_b)
    lam = jnp.where(s_b < BIG, s_hit * irho, BIG)
    # (near-)vertical rays: the profile degenerates to the point below the origin
    h0 = terrain_height(hf, ox, oy)
    lam_v = jnp.where((dz < 0) & (oz - h0 <= -dz * max_range), (oz - h0) / jnp.maximum(-dz, 1e-9), BIG)
    return jnp.where(rho < 1e-6, lam_v, lam)


# ----------------------------------------------------------------------------- fast obstacles
OBS_FIELDS = ("rx", "ry", "rz_lo", "rz_hi", "qc", "lx", "ly", "hx", "hy", "c", "s", "active", "is_box")


def prepare_obstacles(obs: Obstacles, origin, kinds=None):
    """Per-slot constants of rays from ``origin`` (one env): (K, 13) float32, see OBS_FIELDS.

    Computing these once per env (not per pixel) matters on XLA:CPU: sin/cos of a yaw fused
    into a pixel loop is evaluated per pixel.
    """
    ox, oy, oz = origin[0], origin[1], origin[2]
    rx = ox - obs.pos[:, 0]
    ry = oy - obs.pos[:, 1]
    sx, sy, sz = obs.size[:, 0], obs.size[:, 1], obs.size[:, 2]
    rz_lo = (obs.pos[:, 2] - sz) - oz
    rz_hi = (obs.pos[:, 2] + sz) - oz
    qc = rx * rx + ry * ry - sx * sx
    c, s = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    lx = c * rx + s * ry
    ly = -s * rx + c * ry
    is_box = (obs.kind == BOX).astype(jnp.float32)
    cols = (rx, ry, rz_lo, rz_hi, qc, lx, ly, sx, sy, c, s, obs.active.astype(jnp.float32), is_box)
    return jnp.stack([jnp.asarray(v, jnp.float32) for v in cols], -1)


def obstacle_hit_prepared(P, dx, dy, dz, kinds=None):
    """Nearest hit distance (BIG if none) of rays d from the prepared origin with all slots.

    ``kinds`` (static tuple of CYLINDER/BOX per slot, e.g. ``ModelSpec().obstacle_kinds``)
    lets each slot compute only its own solid; None computes both and selects by P's kind.
    """
    k_slots = P.shape[0]
    if kinds is not None and len(kinds) != k_slots:
        raise ValueError(f"obstacle_kinds has {len(kinds)} entries but the world has {k_slots} obstacle slots")
    inv_dz = 1.0 / jnp.where(jnp.abs(dz) < 1e-9, 1e-9, dz)
    qa = dx * dx + dy * dy
    inv_qa = 1.0 / jnp.maximum(qa, 1e-12)
    best = jnp.full(jnp.shape(dx), BIG, jnp.float32)
    for k in range(k_slots):
        p = {name: P[k, i] for i, name in enumerate(OBS_FIELDS)}
        tz0 = p["rz_lo"] * inv_dz
        tz1 = p["rz_hi"] * inv_dz
        tz_in = jnp.minimum(tz0, tz1)
        tz_out = jnp.maximum(tz0, tz1)
        kind = None if kinds is None else int(kinds[k])
        if kind in (None, 0):  # CYLINDER
            qb = dx * p["rx"] + dy * p["ry"]
            disc = qb * qb - qa * p["qc"]
            sq = jnp.sqrt(jnp.maximum(disc, 0.0))
            c_in = jnp.where(disc > 0.0, (-qb - sq) * inv_qa, BIG)
            c_out = (sq - qb) * inv_qa
        if kind in (None, BOX):
            ldx = p["c"] * dx + p["s"] * dy
            ldy = p["c"] * dy - p["s"] * dx
            ilx = 1.0 / jnp.where(jnp.abs(ldx) < 1e-9, 1e-9, ldx)
            ily = 1.0 / jnp.where(jnp.abs(ldy) < 1e-9, 1e-9, ldy)
            tx0 = (-p["hx"] - p["lx"]) * ilx
            tx1 = (p["hx"] - p["lx"]) * ilx
            ty0 = (-p["hy"] - p["ly"]) * ily
            ty1 = (p["hy"] - p["ly"]) * ily
            b_in = jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1))
            b_out = jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1))
        if kind is None:
            box = p["is_box"] > 0.5
            h_in, h_out = jnp.where(box, b_in, c_in), jnp.where(box, b_out, c_out)
        elif kind == BOX:
            h_in, h_out = b_in, b_out
        else:
            h_in, h_out = c_in, c_out
        t_in = jnp.maximum(h_in, tz_in)
        t_out = jnp.minimum(h_out, tz_out)
        hit = (p["active"] > 0.5) & (t_in <= t_out) & (t_in >= 0.0)
        best = jnp.minimum(best, jnp.where(hit, t_in, BIG))
    return best
