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
   layout (`outliers.sor_mask_lattice`): lattice points look at lattice cells within +-2 and at the
   lowest obstacle points of the cells within +-1, obstacle points at their own solid and the
   lattice around them, outliers at everything. That gives the brute-force answer (`sor_mask`)
   but where two solids nearly touch, at ~1/7 of the C x C cost. A chunk of envs skips what
   cannot change its numbers: every obstacle query when none of its clouds has a solid in
   the box, and the other solids' points when no two solids are close enough to matter.
5. *N points*: when at most ``n_points`` survive, all of them, by compaction; otherwise the
   ``n_points`` with the largest `sampling_scale`, a coarse-to-fine thinning of the map's
   regular layouts as FPS would do it (`sampling.select_points`). The paper samples with farthest-point sampling (`farthest_point_sampling`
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

from terranav_jax.env.sensors.batching import one_env, staged_vmap
from terranav_jax.env.sensors.geometry import inside_obstacles, terrain_height
from terranav_jax.env.sensors.outliers import _sor_verdict, lattice_coords, mean_knn_structured
from terranav_jax.env.sensors.sampling import farthest_point_sampling, sampling_scale, select_points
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
    env_chunk: int = 64  # at most this many envs per chunk of the map + SOR stage under vmap on CPU (GPU: the whole batch)
    select_chunk: int = 64  # ... and of the point selection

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
            select_chunk=16,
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
    ok = ok & jnp.all(jnp.abs(Pv - cfg.box_centre) <= jnp.asarray(cfg.box, jnp.float32), -1)
    if cfg.n_outliers > 0:  # uniform in the crop box
        box = jnp.asarray(cfg.box, jnp.float32)
        out = jax.random.uniform(k_out, (cfg.n_outliers, 3), jnp.float32, -1.0, 1.0) * box + cfg.box_centre
        Pv = jnp.concatenate([Pv, out], 0)
        ok = jnp.concatenate([ok, jnp.ones(cfg.n_outliers, bool)], 0)
    return Pv, ok


def _stage_sor_batch(cfg, hf, obstacles, chassis_pos, chassis_xmat, key):
    """Map points, SOR's verdict and FPS scales of a batch of envs (every argument batched):
    one batch shares `mean_knn_structured`'s decisions on what it can skip."""
    P, ok = jax.vmap(lambda *a: map_points(cfg, *a))(hf, obstacles, chassis_pos, chassis_xmat, key)
    lat_i, lat_j = jax.vmap(lambda P, R: lattice_coords(cfg, P, R))(P, chassis_xmat)
    slot_points = cfg.obstacle_points if obstacles is not None else 1
    md = mean_knn_structured(cfg, P, ok, lat_i, lat_j, slot_points)
    keep = jax.vmap(lambda m, o: _sor_verdict(cfg, m, o))(md, ok)

    def scale(obstacles, chassis_pos, chassis_xmat):
        slots = None
        if obstacles is not None:  # the slots map_points sampled (nearest the box centre)
            R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
            head = R[:2, 0] * jax.lax.rsqrt(jnp.maximum(R[0, 0] ** 2 + R[1, 0] ** 2, 1e-12))
            slots = nearest_slots(cfg, obstacles, jnp.asarray(chassis_pos, jnp.float32)[:2] + cfg.box_forward * head)
        return sampling_scale(cfg, obstacles, slots)

    return P, keep, jax.vmap(scale)(obstacles, chassis_pos, chassis_xmat)


def _stage_sor(cfg, hf, obstacles, chassis_pos, chassis_xmat, key):
    """`_stage_sor_batch` of one env."""
    return one_env(lambda *a: _stage_sor_batch(cfg, *a))(hf, obstacles, chassis_pos, chassis_xmat, key)


def _stage_select(cfg, P, keep, scale):
    if cfg.sampler == "fps":
        idx, n_valid = farthest_point_sampling(P, keep, cfg.n_points)
    else:
        idx, n_valid = select_points(P, keep, scale, cfg.n_points)
    return P[idx].astype(jnp.float32), jnp.arange(cfg.n_points) < n_valid


def solid_rank(cfg: PointConfig, hf, obstacles, chassis_pos, chassis_xmat, key):
    """How many of the slots `map_points` samples have surface points in or near the crop box
    (before map noise, whether or not under the terrain). Only the order in which the envs are chunked
    (`staged_vmap`): envs with solids in view share chunks, and the others skip the obstacle
    queries together. A wrong rank costs time, never numbers."""
    if obstacles is None:
        return jnp.zeros((), jnp.int32)
    R = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
    pos = jnp.asarray(chassis_pos, jnp.float32)
    head = R[:2, 0] * jax.lax.rsqrt(jnp.maximum(R[0, 0] ** 2 + R[1, 0] ** 2, 1e-12))
    op, o_ok = obstacle_surface_points(cfg, obstacles, nearest_slots(cfg, obstacles, pos[:2] + cfg.box_forward * head))
    d = op - pos
    local = jnp.stack([d[:, 0] * R[0, k] + d[:, 1] * R[1, k] + d[:, 2] * R[2, k] for k in range(3)], -1)
    near_box = jnp.asarray(cfg.box, jnp.float32) + 3.0 * cfg.map_noise  # points the noise may move in
    inside = o_ok & jnp.all(jnp.abs(local - cfg.box_centre) <= near_box, -1)
    return jnp.sum(jnp.any(inside.reshape(-1, cfg.obstacle_points), -1)).astype(jnp.int32)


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
    ``cfg.env_chunk`` envs and the selection in chunks of ``cfg.select_chunk`` (cache-sized),
    the envs sorted by `solid_rank` so that those with solids in view share chunks (the same
    points and masks, in the batch's order).
    """
    fn = _FNS.get(cfg)
    if fn is None:
        fn = _FNS[cfg] = staged_vmap(
            [(lambda *a: _stage_sor_batch(cfg, *a), cfg.env_chunk, True),
             (lambda *a: _stage_select(cfg, *a), cfg.select_chunk)],
            order=lambda *a: solid_rank(cfg, *a),
        )
    xmat = jnp.asarray(chassis_xmat, jnp.float32)
    if cfg.frame == "heading":
        xmat = heading_matrix(xmat).reshape(xmat.shape)
    return fn(hf, obstacles, jnp.asarray(chassis_pos, jnp.float32), xmat, key)
