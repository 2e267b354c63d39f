"""Sensors against MuJoCo's own ray caster (mj_ray / mj_multiRay) and their contracts.

Oracle: `terranav_jax.env.sensors.oracle.mujoco_world` builds the native model of a world
(write_world) with the vehicle at the given pose; rays exclude the vehicle (chassis body via
bodyexclude, wheel geoms moved to geom group 3 and left out by geomgroup).
"""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from terranav_jax.env.model import ModelSpec
from terranav_jax.env.sensors import (
    WHEEL_PLANE_Z,
    DepthConfig,
    LaserConfig,
    PointConfig,
    SensorConfig,
    band_rows,
    beam_dirs,
    camera_pose,
    laser_scan,
    lidar_pose,
    local_points,
    obstacle_distance,
    pixel_rays,
    render_depth,
    render_rgb,
    sense,
    z_depth,
)
from terranav_jax.env.sensors import oracle
from terranav_jax.env.sensors.collision import collision_camera, reading_range, reads_band_of
from terranav_jax.env.sensors import outliers as SOR
from terranav_jax.env.sensors import points as PT
from terranav_jax.env.sensors import sampling as SMP
from terranav_jax.env.sensors.shading import SKY
from terranav_jax.env.sensors.synthetic import RIDE_HEIGHT, euler_to_xmat
from terranav_jax.env.sensors.synthetic import random_world as _random_world
from terranav_jax.env.world import BOX, CYLINDER, HIDDEN_Z, HeightField, Obstacles, height_at

KINDS = tuple(int(k) for k in ModelSpec().obstacle_kinds)
TOL = lambda ref: np.maximum(0.02, 0.01 * ref)  # noqa: E731

# jitted entry points (a config is static): eager dispatch of these graphs is slow
_static0 = functools.partial(jax.jit, static_argnums=0)
depth_j = _static0(render_depth)
rgb_j = _static0(render_rgb)
points_j = _static0(local_points)
sense_j = _static0(sense)
map_points_j = _static0(PT.map_points)
sor_j = _static0(SOR.sor_mask)
world_j = jax.jit(_random_world, static_argnames="max_tilt_deg")


def random_world(key, max_tilt_deg=15.0):  # noqa: F811  (jitted, one compile per tilt)
    return world_j(key, max_tilt_deg=max_tilt_deg)


def _worlds(seeds, tilt):
    return jax.vmap(lambda k: world_j(k, max_tilt_deg=tilt))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))


def _at(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _flat_world(z0=1.0, obstacles=None):
    hf = HeightField(jnp.full((128, 128), z0, jnp.float32))
    if obstacles is None:
        k = len(KINDS)
        obstacles = Obstacles(
            pos=jnp.tile(jnp.array([0.0, 0.0, HIDDEN_Z]), (k, 1)),
            size=jnp.full((k, 3), 0.3),
            yaw=jnp.zeros(k),
            kind=jnp.array(KINDS, jnp.int32),
            active=jnp.zeros(k, bool),
        )
    return hf, obstacles


def _one_obstacle(kind, pos, size, yaw=0.0, slot=None):
    k = len(KINDS)
    slot = KINDS.index(kind) if slot is None else slot
    p = np.tile([0.0, 0.0, HIDDEN_Z], (k, 1))
    s = np.full((k, 3), 0.3)
    p[slot], s[slot] = pos, size
    act = np.zeros(k, bool)
    act[slot] = True
    y = np.zeros(k)
    y[slot] = yaw
    return Obstacles(jnp.asarray(p, jnp.float32), jnp.asarray(s, jnp.float32), jnp.asarray(y, jnp.float32), jnp.array(KINDS, jnp.int32), jnp.asarray(act))


# ----------------------------------------------------------------------------- camera model
def test_pixel_rays_convention():
    cfg = DepthConfig()
    D = pixel_rays(cfg)
    chex.assert_shape(D, (100, 100, 3))
    assert D.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(D, axis=-1), 1.0, atol=1e-6)
    assert np.all(D[..., 2] < 0)  # looks along -z
    assert D[0, 50, 1] > 0 > D[-1, 50, 1]  # row 0 is the top
    assert D[50, 0, 0] < 0 < D[50, -1, 0]  # column 0 is the left
    # corner pixel centres at the documented fov (square pixels, fovy 60)
    t = np.tan(np.radians(30))
    np.testing.assert_allclose(D[0, -1, 0] / -D[0, -1, 2], t * 99 / 100, rtol=1e-5)
    np.testing.assert_allclose(D[0, -1, 1] / -D[0, -1, 2], t * 99 / 100, rtol=1e-5)
    # z-depth = ray distance * cos(angle to the axis)
    np.testing.assert_allclose(np.asarray(z_depth(jnp.ones((100, 100)), cfg)), -D[..., 2], rtol=1e-6)


def test_mount_poses_match_mujoco():
    hf, obs, _, _ = random_world(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    for _ in range(3):
        R = np.asarray(euler_to_xmat(*rng.uniform(-0.5, 0.5, 3)))
        pos = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 2.0])
        m, d = oracle.mujoco_world(hf, obs, pos, R)
        cp, cR = oracle.camera_pose_mj(m, d)
        jp, jR = camera_pose(jnp.asarray(pos), jnp.asarray(R))
        np.testing.assert_allclose(np.asarray(jp), cp, atol=1e-5)
        np.testing.assert_allclose(np.asarray(jR), cR, atol=1e-5)
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "lidar")
        lp, lR = lidar_pose(jnp.asarray(pos), jnp.asarray(R))
        np.testing.assert_allclose(np.asarray(lp), d.site_xpos[sid], atol=1e-5)
        np.testing.assert_allclose(np.asarray(lR).ravel(), d.site_xmat[sid], atol=1e-5)
        # camera fov in the model matches the config
        assert m.cam_fovy[0] == DepthConfig().fovy_deg


# ----------------------------------------------------------------------------- depth
SEEDS = (11, 12, 13, 14, 15)


@pytest.fixture(scope="module")
def depth_states():
    worlds = _worlds(SEEDS, tilt=20.0)
    hf, obs, pos, R = worlds
    cam_pos, cam_xmat = jax.vmap(camera_pose)(pos, R)
    refs = []
    for i in range(len(SEEDS)):
        m, d = oracle.mujoco_world(*_at(worlds, i))
        refs.append(oracle.mujoco_depth(DepthConfig(), m, d))
    return hf, obs, cam_pos, cam_xmat, np.stack(refs)


@pytest.mark.parametrize("method", ["columns", "reference"])
def test_depth_against_mj_ray(depth_states, method):
    hf, obs, cam_pos, cam_xmat, refs = depth_states
    cfg = DepthConfig(method=method, obstacle_kinds=KINDS)
    imgs = np.asarray(jax.jit(jax.vmap(lambda *a: render_depth(cfg, *a)))(hf, obs, cam_pos, cam_xmat))
    ok = np.abs(imgs - refs) <= TOL(refs)
    rates = ok.mean(axis=(1, 2))
    print(f"{method}: share of pixels within max(2 cm, 1%) of mj_ray per state: {np.round(rates, 5)}, all {ok.mean():.5f}")
    assert ok.mean() >= 0.99 and rates.min() >= 0.985
    # the states are not trivial: terrain, obstacles and sky all appear
    assert (refs < 10).mean() > 0.5 and (refs >= 10).any()


def test_depth_level_camera_is_exact():
    worlds = _worlds((21, 22), tilt=0.0)
    hf, obs, pos, R = worlds
    cfg = DepthConfig(obstacle_kinds=KINDS)
    cam_pos, cam_xmat = jax.vmap(camera_pose)(pos, R)
    imgs = np.asarray(jax.jit(jax.vmap(lambda *a: render_depth(cfg, *a)))(hf, obs, cam_pos, cam_xmat))
    for i in range(2):
        m, d = oracle.mujoco_world(*_at(worlds, i))
        ref = oracle.mujoco_depth(cfg, m, d)
        ok = np.abs(imgs[i] - ref) <= TOL(ref)
        assert ok.mean() >= 0.999, ok.mean()


def test_depth_unbatched_equals_batched_and_no_retrace(depth_states):
    hf, obs, cam_pos, cam_xmat, _ = depth_states
    cfg = DepthConfig(obstacle_kinds=KINDS)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def one(hf, obs, p, R):
        return render_depth(cfg, hf, obs, p, R)

    a = one(*_at((hf, obs, cam_pos, cam_xmat), 0))
    b = one(*_at((hf, obs, cam_pos, cam_xmat), 1))
    chex.assert_shape([a, b], (100, 100))
    chex.assert_type([a, b], jnp.float32)
    batched = jax.jit(jax.vmap(lambda *x: render_depth(cfg, *x)))(hf, obs, cam_pos, cam_xmat)
    chex.assert_shape(batched, (len(SEEDS), 100, 100))
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(b), atol=1e-4)
    assert float(jnp.min(a)) >= 0.0 and float(jnp.max(a)) <= cfg.max_range


def test_depth_band_flat_ground_and_obstacle_distance():
    cfg = DepthConfig(obstacle_kinds=KINDS)
    assert band_rows(cfg) == 55
    f = jax.jit(lambda hf, obs, p, R: render_depth(cfg, hf, obs, *camera_pose(p, R)))
    hf, obs = _flat_world(1.0)
    for ride in (RIDE_HEIGHT - 0.03, RIDE_HEIGHT, RIDE_HEIGHT + 0.1):
        for yaw in (0.0, 2.0):
            pos = jnp.array([1.0, -2.0, 1.0 + ride])
            img = f(hf, obs, pos, euler_to_xmat(yaw, 0.0, 0.0))
            assert float(obstacle_distance(img, cfg)) >= 5.0  # flat ground is never an obstacle
            assert float(img.min()) < 1.0  # ... although the image's bottom sees it within ~1 m
    # a pillar 3 m ahead: d_obs is the distance to its face along the nearest band pixel
    obs = _one_obstacle(CYLINDER, (4.0, -2.0, 1.5), (0.3, 0.3, 1.0))
    img = f(hf, obs, jnp.array([1.0, -2.0, 1.0 + RIDE_HEIGHT]), jnp.eye(3))
    d_obs = float(obstacle_distance(img, cfg))
    assert abs(d_obs - (4.0 - 0.3 - 1.42)) < 0.02, d_obs


def test_plane_caster_on_flat_fields_equals_mj_ray_and_the_columns_caster():
    """method="plane" (what the env renders on scenarios without relief) on flat fields at two
    heights, tilted cameras and positions near the edge (rays that leave the field miss):
    mj_ray's image, and the columns caster's, for depth and the shaded image."""
    plane = DepthConfig(method="plane", obstacle_kinds=KINDS)
    columns = DepthConfig(obstacle_kinds=KINDS)
    depth = jax.jit(lambda cfg, *a: render_depth(cfg, *a), static_argnums=0)
    poses = [((1.0, -2.0), 0.3, 0.0, 0.0), ((17.5, 3.0), 0.2, 8.0, -15.0), ((-16.0, -17.0), 3.6, -20.0, 12.0)]
    for z0 in (0.5, 1.5):
        obs = _one_obstacle(CYLINDER, (4.5, -2.0, z0 + 0.5), (0.3, 0.3, 1.0))
        hf, _ = _flat_world(z0, obs)
        for (x, y), yaw, pitch, roll in poses:
            pos = jnp.array([x, y, z0 + RIDE_HEIGHT + 0.05])
            R = euler_to_xmat(yaw, np.deg2rad(pitch), np.deg2rad(roll))
            cam = camera_pose(pos, R)
            img = np.asarray(depth(plane, hf, obs, *cam))
            ref = oracle.mujoco_depth(plane, *oracle.mujoco_world(hf, obs, pos, R))
            assert (np.abs(img - ref) <= TOL(ref)).mean() >= 0.9999, (z0, x, y)
            # the columns caster agrees but for a few grazing pixels at max_range (it misses them)
            assert (np.abs(img - np.asarray(depth(columns, hf, obs, *cam))) <= 2e-3).mean() >= 0.999
            rgb_diff = np.abs(np.asarray(rgb_j(plane, hf, obs, *cam)) - np.asarray(rgb_j(columns, hf, obs, *cam)))
            assert (rgb_diff.max(-1) <= 2e-3).mean() >= 0.999
            if x > 17.0:  # near the edge: some rays leave the field and see the sky
                assert (ref >= plane.max_range).any() and (img >= plane.max_range).any()


def test_depth_noise_is_optional():
    hf, obs, pos, R = random_world(jax.random.PRNGKey(3))
    cp, cR = camera_pose(pos, R)
    clean = depth_j(DepthConfig(obstacle_kinds=KINDS), hf, obs, cp, cR, jax.random.PRNGKey(1))
    same = depth_j(DepthConfig(obstacle_kinds=KINDS), hf, obs, cp, cR)
    np.testing.assert_array_equal(np.asarray(clean), np.asarray(same))  # off by default
    cfg = DepthConfig(obstacle_kinds=KINDS, noise_std=0.02, noise_dropout=0.01)
    noisy = depth_j(cfg, hf, obs, cp, cR, jax.random.PRNGKey(1))
    again = depth_j(cfg, hf, obs, cp, cR, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(noisy), np.asarray(again))
    assert float(jnp.mean(jnp.abs(noisy - clean))) > 1e-3
    assert float(noisy.min()) >= 0 and float(noisy.max()) <= cfg.max_range


# ----------------------------------------------------------------------------- laser
def test_laser_against_mj_ray():
    cfg = LaserConfig(obstacle_kinds=KINDS)
    worlds = _worlds(range(30, 36), tilt=15.0)
    hf, obs, pos, R = worlds
    sp, sR = jax.vmap(lidar_pose)(pos, R)
    scans = np.asarray(jax.jit(jax.vmap(lambda *a: laser_scan(cfg, *a)))(hf, obs, sp, sR))
    chex.assert_shape(scans, (6, 10))
    assert scans.dtype == np.float32
    for i in range(6):
        m, d = oracle.mujoco_world(*_at(worlds, i))
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "lidar")
        dirs = beam_dirs(cfg) @ d.site_xmat[sid].reshape(3, 3).T
        ref, _ = oracle.cast(m, d, d.site_xpos[sid], dirs)
        ref = np.minimum(np.nan_to_num(ref, nan=cfg.max_range), cfg.max_range)
        np.testing.assert_allclose(scans[i], ref, atol=1e-3)
    assert (scans < cfg.max_range).mean() > 0.3  # beams do hit things
    # beam 0 points right, the last one left, in the chassis frame
    B = beam_dirs(cfg)
    assert B[0, 1] < -0.99 and B[-1, 1] > 0.99


# ----------------------------------------------------------------------------- points
def _surface_residual(pt, obs):
    """Distance of a world point to the nearest active obstacle's surface (inf if none)."""
    best = np.inf
    for k in range(obs.pos.shape[0]):
        if not bool(obs.active[k]):
            continue
        p, s, yaw = np.asarray(obs.pos[k]), np.asarray(obs.size[k]), float(obs.yaw[k])
        r = pt - p
        if int(obs.kind[k]) == BOX:
            c, sn = np.cos(yaw), np.sin(yaw)
            r = np.array([c * r[0] + sn * r[1], -sn * r[0] + c * r[1], r[2]])
            q = np.abs(r) - s
            sd = np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)
        else:
            q = np.array([np.hypot(r[0], r[1]) - s[0], abs(r[2]) - s[2]])
            sd = np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)
        best = min(best, abs(sd))
    return best


@pytest.mark.parametrize("box_forward,frame", [(0.0, "chassis"), (1.5, "chassis"), (0.0, "heading")])
def test_points_on_surface_and_in_box(box_forward, frame):
    """Points map back onto the surface through their frame's pose: the tilted chassis's, or
    (frame="heading") its yaw alone with z along gravity."""
    cfg = PointConfig(map_noise=0.0, n_outliers=0, box_forward=box_forward, frame=frame)
    worlds = _worlds((41, 42), tilt=10.0)
    f = jax.jit(jax.vmap(lambda *a: local_points(cfg, *a)))
    pts, mask = f(*worlds, jax.random.split(jax.random.PRNGKey(0), 2))
    chex.assert_shape(pts, (2, cfg.n_points, 3))
    chex.assert_shape(mask, (2, cfg.n_points))
    chex.assert_type(pts, jnp.float32)
    for i in range(2):
        hf, obs, pos, R = _at(worlds, i)
        m, d = oracle.mujoco_world(hf, obs, pos, R)
        P = np.asarray(pts[i])[np.asarray(mask[i])]
        if frame == "heading":
            yaw = np.arctan2(np.asarray(R)[1, 0], np.asarray(R)[0, 0])
            assert np.degrees(np.arccos(np.asarray(R)[2, 2])) > 2.0  # the chassis is tilted
            R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        assert len(P) == cfg.n_points
        centre = np.array([box_forward, 0.0, 0.0])
        assert np.all(np.abs(P - centre) <= np.array(cfg.box) + 1e-5)  # inside the crop box (vehicle frame)
        # the box (and so the lattice) covers 2.5 + box_forward metres ahead, 2.5 - box_forward behind
        ahead = np.mean(P[:, 0] > 0)
        np.testing.assert_allclose(ahead, (2.5 + box_forward) / 5.0, atol=0.12)
        W = P @ np.asarray(R).T + np.asarray(pos)  # back to the world
        # straight down from above each point: the first surface is the point itself for terrain
        # and obstacle-top points; side-wall points lie on their solid's surface
        down = oracle.cast_each(m, d, W + np.array([0, 0, 20.0]), np.tile([0, 0, -1.0], (len(W), 1)))
        on_top = np.abs(down - 20.0) < 2e-3
        on_wall = np.array([_surface_residual(w, obs) < 2e-3 for w in W])
        assert np.all(on_top | on_wall)
        n_terrain = np.sum(np.abs(W[:, 2] - np.asarray(height_at(hf, W[:, 0], W[:, 1]))) < 2e-3)
        assert n_terrain > 0.5 * len(W)


def test_fps_distinct_and_covering():
    P = jax.random.uniform(jax.random.PRNGKey(0), (1500, 3), minval=-1.0, maxval=1.0) * jnp.array([2.5, 2.5, 0.5])
    valid = jnp.ones(1500, bool).at[::7].set(False)
    idx, n = jax.jit(SMP.farthest_point_sampling, static_argnums=2)(P, valid, 64)
    idx = np.asarray(idx)
    assert int(n) == 64 and len(set(idx.tolist())) == 64 and np.all(np.asarray(valid)[idx])
    Pn, S = np.asarray(P)[np.asarray(valid)], np.asarray(P)[idx]
    cover = np.sqrt(((Pn[:, None] - S[None]) ** 2).sum(-1)).min(1).max()
    pair = np.sqrt(((S[:, None] - S[None]) ** 2).sum(-1)) + np.eye(64) * 1e9
    assert cover <= pair.min() + 1e-5  # FPS: covering radius <= min spacing of the picks
    for sx in (-1, 1):  # every quadrant of the box is covered
        for sy in (-1, 1):
            assert np.any((np.sign(S[:, 0]) == sx) & (np.sign(S[:, 1]) == sy))
    # fewer valid points than requested: all of them, then a masked tail
    idx2, n2 = SMP.farthest_point_sampling(P, jnp.arange(1500) < 10, 64)
    assert int(n2) == 10 and set(np.asarray(idx2)[:10].tolist()) == set(range(10))


def test_selection_gives_the_fps_encoder_output_when_few_survive():
    """At most n_points survivors: compaction gives exactly FPS's set, so a max-pooled PointNet
    (T-Net included) gives the same features, bit for bit."""
    from terranav_jax.nets.encoders import PointNetEncoder

    cfg = PointConfig(n_points=512)  # more than the C = 303 candidates: every world
    net = PointNetEncoder((16, 32, 64), (32, 16), (16, 32, 64))
    stage = jax.jit(lambda *a: PT._stage_sor(cfg, *a))
    fps = jax.jit(SMP.farthest_point_sampling, static_argnums=2)
    params = None
    for seed in range(4):
        hf, obs, pos, R = random_world(jax.random.PRNGKey(seed))
        P, keep, scale = stage(hf, obs, pos, R, jax.random.PRNGKey(seed + 9))
        idx, n = SMP.select_points(P, keep, scale, cfg.n_points)
        f_idx, f_n = fps(P, keep, cfg.n_points)
        assert int(n) == int(f_n) == int(keep.sum())
        assert set(np.asarray(idx).tolist()) == set(np.asarray(f_idx).tolist())
        ours, theirs = P[idx][None], P[f_idx][None]
        params = params or net.init(jax.random.PRNGKey(0), ours)
        chex.assert_trees_all_close(net.apply(params, ours), net.apply(params, theirs), atol=0.0, rtol=0.0)
    # ... and through local_points (the env's entry point)
    pts, mask = points_j(cfg, hf, obs, pos, R, jax.random.PRNGKey(seed + 9))
    chex.assert_trees_all_close(net.apply(params, pts[None]), net.apply(params, theirs), atol=0.0, rtol=0.0)
    assert int(mask.sum()) == int(n)


def test_selection_when_more_survive_thins_coarse_to_fine():
    """More survivors than n_points: n distinct survivors, those with the largest sampling
    scale; every survivor lies within 2.5x FPS's covering radius of a kept point (measured on
    12 random worlds: 0.19 m against FPS's 0.11 m for the paper preset, 0.60 against 0.48 m for
    64 of ~226 points), and solids keep about FPS's share of the points."""
    fps = jax.jit(SMP.farthest_point_sampling, static_argnums=2)
    for cfg in (PointConfig.paper(), PointConfig(n_points=64)):
        stage = jax.jit(lambda *a, cfg=cfg: PT._stage_sor(cfg, *a))
        n_lat = cfg.grid**2
        for seed in range(2):
            hf, obs, pos, R = random_world(jax.random.PRNGKey(seed))
            P, keep, scale = stage(hf, obs, pos, R, jax.random.PRNGKey(seed + 7))
            assert int(keep.sum()) > cfg.n_points
            idx, n = SMP.select_points(P, keep, scale, cfg.n_points)
            idx, P, keep, scale = np.asarray(idx), np.asarray(P), np.asarray(keep), np.asarray(scale)
            assert int(n) == cfg.n_points and len(set(idx.tolist())) == cfg.n_points and keep[idx].all()
            dropped = np.setdiff1d(np.nonzero(keep)[0], idx)
            assert scale[idx].min() >= scale[dropped].max()
            S = P[keep]
            cover = lambda I: np.sqrt(((S[:, None] - P[I][None]) ** 2).sum(-1)).min(1).max()  # noqa: E731
            f_idx = np.asarray(fps(jnp.asarray(P), jnp.asarray(keep), cfg.n_points)[0])
            assert cover(idx) <= 2.5 * cover(f_idx)
            share = np.mean(f_idx >= n_lat)  # FPS's share of points on solids and outliers
            assert 0.5 * share <= np.mean(idx >= n_lat) <= 2.5 * share
    # sampler="fps" takes FPS's own points instead (the paper's sampler)
    fps_cfg = PointConfig(n_points=64, sampler="fps")
    pts, mask = PT._stage_select(fps_cfg, jnp.asarray(P), jnp.asarray(keep), jnp.asarray(scale))
    np.testing.assert_array_equal(np.asarray(pts), P[f_idx])
    assert bool(mask.all())
    with pytest.raises(ValueError, match="sampler must be 'select' or 'fps'"):
        PointConfig(sampler="random")


def test_chunked_and_one_wide_vmap_give_the_same_sensing():
    """The CPU chunking (here 2 chunks of 4 envs, one padded) and one wide vmap (what a GPU
    runs: chunk = the batch) give the same images and points, up to float rounding: XLA
    compiles the two programs apart, and under the suite's fast-compile flags (conftest) it may
    round them differently, so a depth ray grazing a silhouette edge can land on the other
    surface (measured: bit-identical under XLA's default emitters; here 168 of 70 000 depth
    pixels differ by more than 1e-4, 128 of them in one image where rays graze a slope; points,
    masks and d_obs agree)."""
    import dataclasses

    from terranav_jax.env.sensors.batching import chunk_size

    assert chunk_size(4, 7, backend="cpu") == 4 and chunk_size(4, 7, backend="gpu") == 7
    assert chunk_size(16, 34, backend="cpu") == 12 and chunk_size(256, 34, backend="cpu") == 34  # even chunks
    worlds = _worlds(range(60, 67), tilt=10.0)
    keys = jax.random.split(jax.random.PRNGKey(3), 7)
    base = SensorConfig.make(("depth", "points"))
    outs = []
    for chunk in (4, 7):
        cfg = dataclasses.replace(base, depth=dataclasses.replace(base.depth, env_chunk=chunk),
                                  points=dataclasses.replace(base.points, env_chunk=chunk, select_chunk=chunk))
        outs.append(jax.jit(jax.vmap(lambda *a, cfg=cfg: sense(cfg, *a)))(*worlds, keys))
    chunked, wide = jax.device_get(outs)
    assert set(chunked) == set(wide)
    for k in chunked:
        x, y = np.asarray(chunked[k]), np.asarray(wide[k])
        chex.assert_equal_shape((x, y))
        differ = (x != y) if x.dtype == bool else ~np.isclose(x, y, rtol=1e-4, atol=1e-4)
        assert differ.mean() <= (0.01 if k == "depth" else 0.0), (k, int(differ.sum()), x.size)


def test_structured_sor_equals_brute_force_on_random_worlds():
    """The structured neighbour search of `sor_mask_lattice` keeps the brute-force set: on 8
    random worlds per preset (obstacles placed ahead, some touching), at most 1 point differs
    in all (measured over 40 worlds: 0-2 of ~46 000 valid points)."""
    for cfg in (PointConfig.paper(), PointConfig(n_outliers=16)):
        lat = jax.jit(lambda P, ok, R, cfg=cfg: SOR.sor_mask_lattice(cfg, P, ok, *SOR.lattice_coords(cfg, P, R)))
        maps = jax.jit(lambda *a, cfg=cfg: PT.map_points(cfg, *a))
        differ = 0
        for seed in range(8):
            hf, obs, pos, R = random_world(jax.random.PRNGKey(seed))
            Pc, ok = maps(hf, obs, pos, R, jax.random.PRNGKey(seed + 100))
            differ += int(np.sum(np.asarray(lat(Pc, ok, R)) != np.asarray(sor_j(cfg, Pc, ok))))
        assert differ <= 1, (cfg.grid, differ)


def test_streamed_k_smallest_equals_k_passes_with_ties():
    """`_smallest_of_columns` (one insertion pass over columns) gives `_k_smallest`'s k smallest
    distinct values, ties, inf and rows with fewer than k finite values included."""
    rng = np.random.default_rng(0)
    d2 = rng.integers(0, 6, (200, 40)).astype(np.float32)  # many exact ties
    d2[rng.random(d2.shape) < 0.3] = np.inf
    d2[:5, 3:] = np.inf  # rows with at most 3 finite values
    for k in (1, 3, 4):
        passes = SOR._k_smallest(jnp.asarray(d2), k)
        streamed = SOR._smallest_of_columns([jnp.asarray(d2[:, c]) for c in range(d2.shape[1])], k)
        np.testing.assert_array_equal(np.stack(passes), np.stack(streamed))
        for row in range(0, 200, 37):  # and numpy's k smallest distinct values
            want = np.unique(d2[row][np.isfinite(d2[row])])[:k]
            np.testing.assert_array_equal(np.stack(streamed)[:len(want), row], want)


def test_sor_skips_only_work_that_cannot_change_it():
    """`mean_knn_structured` skips, per batch, the obstacle queries when no cloud has a valid
    obstacle point and the other slots' points when every bound beats the k-th nearest: the
    same mean k-NN distances, bit for bit, as computing everything, in batches that take each
    path (no solid in the box; solids in the box, none near another; solids nearly touching)."""
    for cfg in (PointConfig.paper(), PointConfig(n_outliers=16)):
        n_lat, sp = cfg.grid**2, cfg.obstacle_points
        n_obs = 3 * sp

        def knn(P, ok, R, skip, cfg=cfg):
            i, j = jax.vmap(lambda P, R: SOR.lattice_coords(cfg, P, R))(P, R)
            return SOR.mean_knn_structured(cfg, P, ok, i, j, sp, skip=skip, return_skips=True)

        knn_j = jax.jit(knn, static_argnums=3)
        hf, obs, pos, R = _worlds(range(40, 52), tilt=10.0)
        keys = jax.random.split(jax.random.PRNGKey(7), 12)
        maps = jax.jit(jax.vmap(lambda *a, cfg=cfg: PT.map_points(cfg, *a)))
        P, ok = maps(hf, obs, pos, R, keys)
        # each world alone: does it need the other slots' points?
        cross = np.array([bool(knn_j(P[e:e + 1], ok[e:e + 1], R[e:e + 1], True)[1]["cross"]) for e in range(12)])
        has_obs = np.asarray(ok[:, n_lat:n_lat + n_obs]).any(1)
        assert cross.any() and (has_obs & ~cross).any(), (cross, has_obs)
        far = dataclasses.replace(obs, pos=obs.pos + jnp.array([60.0, 0.0, 0.0]))
        Pf, okf = maps(hf, far, pos, R, keys)
        assert not np.asarray(okf[:, n_lat:n_lat + n_obs]).any()
        apart = np.nonzero(has_obs & ~cross)[0]
        batches = {"no solid": (Pf, okf, R, (False, False)),
                   "apart": (P[apart], ok[apart], R[apart], (True, False)),
                   "all": (P, ok, R, (True, True))}
        for name, (Pb, okb, Rb, expect) in batches.items():
            md, skips = knn_j(Pb, okb, Rb, True)
            full, _ = knn_j(Pb, okb, Rb, False)
            assert (bool(skips["obstacles"]), bool(skips["cross"])) == expect, name
            np.testing.assert_array_equal(np.asarray(md), np.asarray(full), err_msg=name)


def test_points_chunked_in_solid_rank_order_equal_the_batch_order(monkeypatch):
    """Under vmap the point cloud chunks its envs sorted by `solid_rank`, so that envs with
    solids in the crop box share chunks and the others' chunks skip the obstacle queries
    together: the same points and masks, in the batch's order, as chunking the envs as they
    come. The rank finds every env with a valid obstacle point, and the batch is laid out so
    that sorting moves envs across chunks (one such env in each chunk of 4 as they come)."""
    cfg = PointConfig(n_outliers=16, env_chunk=4, select_chunk=4)
    n_lat, n_obs = cfg.grid**2, 3 * cfg.obstacle_points
    hf, obs, pos, R = _worlds(range(40, 52), tilt=10.0)  # solids placed ahead of every vehicle
    keys = jax.random.split(jax.random.PRNGKey(7), 12)
    in_view = np.arange(12) % 4 == 0  # one env in each chunk of 4 keeps its solids, 60 m away elsewhere
    obs = dataclasses.replace(obs, pos=obs.pos + jnp.asarray(np.where(in_view, 0.0, 60.0))[:, None, None] * jnp.array([1.0, 0.0, 0.0]))
    batch = (hf, obs, pos, R, keys)
    _, ok = jax.jit(jax.vmap(lambda *a: PT.map_points(cfg, *a)))(*batch)
    has = np.asarray(ok[:, n_lat:n_lat + n_obs]).any(1)
    np.testing.assert_array_equal(has, in_view)
    rank = np.asarray(jax.vmap(lambda *a: PT.solid_rank(cfg, *a))(*batch))
    np.testing.assert_array_equal(rank > 0, has)
    assert not np.array_equal(np.argsort(rank, stable=True), np.arange(12))  # sorting moves envs

    def points(*a):
        PT._FNS.pop(cfg, None)  # the next trace builds the staged function afresh
        return jax.device_get(jax.jit(jax.vmap(lambda *b: PT.local_points(cfg, *b)))(*a))

    ranked = points(*batch)
    monkeypatch.setattr(PT, "solid_rank", lambda cfg, *a: jnp.zeros((), jnp.int32))  # the batch's order
    as_they_come = points(*batch)
    PT._FNS.pop(cfg, None)
    for x, y in zip(ranked, as_they_come):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_sor_removes_injected_outliers():
    cfg = PointConfig()
    g = (np.arange(14) + 0.5) / 14 * 5 - 2.5
    X, Y = np.meshgrid(g, g)
    lattice = np.stack([X.ravel(), Y.ravel(), 0.05 * np.sin(X.ravel())], -1)
    rng = np.random.default_rng(0)
    lattice = lattice + rng.normal(0, 0.02, lattice.shape)
    outliers = np.stack([rng.uniform(-2.5, 2.5, 8), rng.uniform(-2.5, 2.5, 8), rng.choice([-1, 1], 8) * rng.uniform(1.0, 3.0, 8)], -1)
    P = jnp.asarray(np.concatenate([lattice, outliers]), jnp.float32)
    keep = np.asarray(sor_j(cfg, P, jnp.ones(len(P), bool)))
    assert not keep[-8:].any()
    assert keep[:-8].mean() >= 0.95
    # full pipeline: the far injected outliers are gone from P_C
    cfg = PointConfig(n_outliers=16)
    hf, obs, pos, R = random_world(jax.random.PRNGKey(5))
    Pc, ok = map_points_j(cfg, hf, obs, pos, R, jax.random.PRNGKey(2))
    keep = np.asarray(sor_j(cfg, Pc, ok))
    Pc, ok = np.asarray(Pc), np.asarray(ok)
    legit = Pc[:-16][ok[:-16]]
    far = [j for j in range(len(Pc) - 16, len(Pc)) if ok[j] and np.sqrt(((legit - Pc[j]) ** 2).sum(-1)).min() > 0.6]
    assert len(far) >= 3 and not keep[far].any()
    # the lattice neighbour search of the pipeline gives the brute-force verdict
    lat = jax.jit(lambda P, ok, R: SOR.sor_mask_lattice(cfg, P, ok, *SOR.lattice_coords(cfg, P, R)))
    Pc, ok = map_points_j(cfg, hf, obs, pos, R, jax.random.PRNGKey(2))
    assert np.sum(np.asarray(lat(Pc, ok, R)) != np.asarray(sor_j(cfg, Pc, ok))) <= 1
    # ... also with the box moved ahead (box_forward): its lattice cells move with it
    cfg = PointConfig(n_outliers=16, box_forward=1.5)
    lat = jax.jit(lambda P, ok, R: SOR.sor_mask_lattice(cfg, P, ok, *SOR.lattice_coords(cfg, P, R)))
    Pc, ok = map_points_j(cfg, hf, obs, pos, R, jax.random.PRNGKey(2))
    assert np.all(np.abs(np.asarray(Pc)[np.asarray(ok)] - [1.5, 0, 0]) <= np.array(cfg.box) + 1e-5)
    i, j = (np.asarray(a)[: cfg.grid**2] for a in SOR.lattice_coords(cfg, Pc, R))
    assert np.mean((i == np.tile(np.arange(cfg.grid), cfg.grid)) & (j == np.repeat(np.arange(cfg.grid), cfg.grid))) > 0.9
    assert np.sum(np.asarray(lat(Pc, ok, R)) != np.asarray(sor_j(cfg, Pc, ok))) <= 1
    # ... and in the gravity-aligned heading frame (frame="heading": the lattice is built in it)
    cfg = PointConfig(n_outliers=16, frame="heading")
    H = PT.heading_matrix(R)
    np.testing.assert_allclose(np.asarray(H)[2], [0, 0, 1])
    np.testing.assert_allclose(np.linalg.det(np.asarray(H)), 1.0, rtol=1e-5)
    lat = jax.jit(lambda P, ok, R: SOR.sor_mask_lattice(cfg, P, ok, *SOR.lattice_coords(cfg, P, R)))  # this cfg
    Pc, ok = map_points_j(cfg, hf, obs, pos, H, jax.random.PRNGKey(2))
    i, j = (np.asarray(a)[: cfg.grid**2] for a in SOR.lattice_coords(cfg, Pc, H))
    assert np.mean((i == np.tile(np.arange(cfg.grid), cfg.grid)) & (j == np.repeat(np.arange(cfg.grid), cfg.grid))) > 0.9
    assert np.sum(np.asarray(lat(Pc, ok, H)) != np.asarray(sor_j(cfg, Pc, ok))) <= 1
    with pytest.raises(ValueError, match="box_forward"):
        PointConfig(box_forward=3.0)
    with pytest.raises(ValueError, match="frame must be 'chassis' or 'heading'"):
        PointConfig(frame="world")


def test_points_pits_below_obstacles_above_wheel_plane():
    x = np.linspace(-20, 20, 128)
    X, Y = np.meshgrid(x, x)
    z = 1.5 - 0.8 * np.clip(1 - ((X - 1.6) ** 2 + (Y - 1.0) ** 2) / 0.8**2, 0, 1)  # a pit ahead-left
    hf = HeightField(jnp.asarray(z, jnp.float32))
    obs = _one_obstacle(BOX, (1.5, -1.5, 1.5 + 0.4), (0.3, 0.3, 0.6), yaw=0.3)
    pos = jnp.array([0.0, 0.0, 1.5 + RIDE_HEIGHT])
    pts, mask = points_j(PointConfig(map_noise=0.0, n_outliers=0), hf, obs, pos, jnp.eye(3), jax.random.PRNGKey(0))
    P = np.asarray(pts)[np.asarray(mask)]
    near_pit = np.hypot(P[:, 0] - 1.6, P[:, 1] - 1.0) < 0.5
    near_box = (np.abs(P[:, 0] - 1.5) < 0.4) & (np.abs(P[:, 1] + 1.5) < 0.4)
    flat = ~near_box & (np.hypot(P[:, 0] - 1.6, P[:, 1] - 1.0) > 1.3) & (np.hypot(P[:, 0] - 1.5, P[:, 1] + 1.5) > 0.9)
    assert near_pit.sum() >= 2 and np.all(P[near_pit, 2] < WHEEL_PLANE_Z - 0.2)
    assert near_box.sum() >= 2 and np.any(P[near_box, 2] > 0.3)
    np.testing.assert_allclose(P[flat, 2], WHEEL_PLANE_Z, atol=0.02)


# ----------------------------------------------------------------------------- rgb / sense
def test_rgb_image():
    cfg = DepthConfig(obstacle_kinds=KINDS)
    hf, obs, pos, R = random_world(jax.random.PRNGKey(1))
    cp, cR = camera_pose(pos, R)
    rgb = np.asarray(rgb_j(cfg, hf, obs, cp, cR))
    depth = np.asarray(depth_j(cfg, hf, obs, cp, cR))
    chex.assert_shape(rgb, (100, 100, 3))
    assert rgb.dtype == np.float32 and rgb.min() >= 0 and rgb.max() <= 1
    sky = depth >= cfg.max_range
    assert sky.any() and np.allclose(rgb[sky], SKY)
    assert rgb[~sky].std(axis=0).max() > 0.02  # shading varies over the surfaces


def _renders(cfg, *args):
    """How many ray-cast images (depth camera, collision band, point map) `sense` builds."""
    return str(jax.make_jaxpr(lambda *a: sense(cfg, *a))(*args)).count("custom_vmap")


def test_sense_pays_only_for_enabled_modalities():
    hf, obs, pos, R = random_world(jax.random.PRNGKey(2))
    key = jax.random.PRNGKey(0)
    laser_only = SensorConfig.make(("laser",))
    out = sense_j(laser_only, hf, obs, pos, R, key)
    assert set(out) == {"laser", "d_obs"}  # d_obs: the collision camera's band, always
    assert _renders(laser_only, hf, obs, pos, R, key) == 1  # the band alone: no image, no point cloud
    both = SensorConfig.make(("depth", "points"))
    assert set(sense_j(both, hf, obs, pos, R, key)) == {"depth", "d_obs", "points", "points_mask"}
    # a 100 x 100 observation camera is not the collision camera: the band is rendered on its own
    assert _renders(both, hf, obs, pos, R, key) == 3
    # the cpu preset's 50 x 50 camera is: d_obs is read from its image, which is rendered once
    cpu = dataclasses.replace(both, depth=dataclasses.replace(both.depth, height=50, width=50))
    assert reads_band_of(cpu.depth, cpu.collision) and _renders(cpu, hf, obs, pos, R, key) == 2
    with pytest.raises(ValueError):
        SensorConfig.make(("sonar",))


def test_collision_band_is_one_rule_for_every_modality():
    """d_obs is the same reading whatever a stage observes (the collision camera's band), and it
    is mj_ray's band minimum."""
    seeds = (61, 62, 63, 64, 65, 66)
    worlds = _worlds(seeds, tilt=20.0)
    key = jax.random.PRNGKey(0)
    keys = jax.random.split(key, len(seeds))
    col = collision_camera(KINDS)
    chex.assert_shape(pixel_rays(col), (band_rows(dataclasses.replace(col, rows=0)), 50, 3))
    assert col.rows == band_rows(col) == 28
    cpu = SensorConfig.make(("depth",))
    cpu = dataclasses.replace(cpu, depth=dataclasses.replace(cpu.depth, height=50, width=50))
    readings = {}
    for name, cfg in (("pose", SensorConfig.make(())), ("points", SensorConfig.make(("points",))),
                      ("laser", SensorConfig.make(("laser",))), ("rgb", SensorConfig.make(("rgb",))),
                      ("paper depth", SensorConfig.make(("depth",))), ("cpu depth", cpu)):
        out = jax.jit(jax.vmap(lambda *a, c=cfg: sense(c, *a)))(*worlds, keys)
        readings[name] = np.asarray(out["d_obs"])
        if name == "cpu depth":  # read from the observation image, exactly
            np.testing.assert_array_equal(readings[name], np.asarray(obstacle_distance(out["depth"], cfg.depth)))
    for name, d in readings.items():  # every stage without the cpu camera renders the same band
        if name != "cpu depth":
            np.testing.assert_allclose(d, readings["pose"], atol=1e-5, err_msg=name)
    for i in range(len(seeds)):  # both are mj_ray's band minimum; the whole 50 x 50 image's
        m, d = oracle.mujoco_world(*_at(worlds, i))  # corner pixels can sit a few cm off under tilt
        ref = float(oracle.mujoco_depth(col, m, d).min())  # (its azimuth planes span the whole image)
        assert abs(readings["pose"][i] - ref) <= float(TOL(ref)), (i, readings["pose"][i], ref)
        assert abs(readings["cpu depth"][i] - ref) <= 0.05, (i, readings["cpu depth"][i], ref)
    assert (readings["pose"] < 5.0).all() and (readings["pose"] < 0.8).any()  # the worlds are not trivial
    with pytest.raises(ValueError, match="rows"):
        DepthConfig(height=50, width=50, rows=51)


def test_a_shorter_collision_range_reads_every_pixel_the_same_below_it():
    """The collision camera cast to 0.8 m or 5 m (what the rewards and the termination read)
    gives min(band, range) of the 10 m camera's band, pixel for pixel; an observation camera
    with the collision camera's rays still supplies d_obs, clipped to that range."""
    from terranav_jax.env.rewards import PRESETS, RewardConfig

    worlds = _worlds((71, 72, 73, 74, 75, 76, 77, 78), tilt=20.0)
    cams = jax.vmap(camera_pose)(worlds[2], worlds[3])
    col = collision_camera(KINDS)
    band = lambda c: np.asarray(jax.vmap(lambda h, o, p, x: depth_j(c, h, o, p, x))(worlds[0], worlds[1], *cams))  # noqa: E731
    far = band(col)
    for r in (5.0, 0.8):
        near = band(dataclasses.replace(col, max_range=r))
        np.testing.assert_array_equal(near, np.minimum(far, r))
        assert (far < r).any() and (far > r).any()  # hits on both sides of the range
    assert reading_range(RewardConfig()) == 5.0  # eq. 11's band is read up to 5 m
    assert reading_range(RewardConfig(terms=PRESETS["R1"])) == reading_range(RewardConfig(terms=PRESETS["R3"])) == 0.8
    cpu = SensorConfig.make(("depth",))
    cpu = dataclasses.replace(cpu, depth=dataclasses.replace(cpu.depth, height=50, width=50)).with_collision_range(5.0)
    assert cpu.collision.max_range == 5.0 and reads_band_of(cpu.depth, cpu.collision)
    out = jax.vmap(lambda *a: sense(cpu, *a))(*worlds, jax.random.split(jax.random.PRNGKey(0), 8))
    np.testing.assert_allclose(np.asarray(out["d_obs"]), np.minimum(far.min((1, 2)), 5.0), atol=1e-5)  # another program
    assert not reads_band_of(dataclasses.replace(cpu.depth, max_range=4.0), cpu.collision)  # too short


def test_worlds_without_solids_sense_the_same_without_the_slots():
    """Where every obstacle slot is inactive (scenarios without pillars, trunks or boxes) the
    env senses with no slots at all, and reads the same. (Bit for bit with XLA's default
    optimisation, measured; under this suite's unoptimised XLA the camera's rounding depends on
    the program around it, and a grazing pixel can flip to another surface.)"""
    from terranav_jax.env import make_env
    from terranav_jax.env.scenario import has_solids, load_scenario

    worlds = _worlds((81, 82, 83, 84), tilt=15.0)
    inactive = worlds[1].replace(active=jnp.zeros_like(worlds[1].active))
    cfg = SensorConfig.make(("depth", "points", "laser"))
    cfg = dataclasses.replace(cfg, depth=dataclasses.replace(cfg.depth, height=50, width=50))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    with_slots = jax.jit(jax.vmap(lambda h, o, p, r, k: sense(cfg, h, o, p, r, k)))(worlds[0], inactive, *worlds[2:], keys)
    without = jax.jit(jax.vmap(lambda h, p, r, k: sense(cfg, h, None, p, r, k)))(worlds[0], *worlds[2:], keys)
    depth = [np.asarray(t.pop("depth")) for t in (with_slots, without)]
    chex.assert_trees_all_close(with_slots, without, atol=1e-5)  # points, mask, laser, d_obs
    assert np.mean(np.abs(depth[0] - depth[1]) <= 1e-4) >= 0.99
    assert (depth[1] < 5.0).mean() > 0.2  # the images see the ground
    assert not has_solids(load_scenario("rugged_open")) and has_solids(load_scenario("rugged_obstacle"))
    assert not make_env("rugged_open").solids and make_env("rugged_obstacle").solids


def test_sensing_the_scenarios_solid_slots_reads_as_all_slots():
    """An env senses only the obstacle slots its scenario can fill (`make_sense_fn(cfg, slots)`,
    each camera's slot kinds cut to match): on worlds whose solids stand in those slots it reads
    as sensing every slot (to float rounding, as above: a separately compiled program)."""
    from terranav_jax.env.sensors import make_sense_fn
    from terranav_jax.env.terrain import World

    hf, obs0, pos, R = _worlds((85, 86, 87, 88), tilt=10.0)
    cfg = SensorConfig.make(("depth", "points", "laser"))
    cfg = dataclasses.replace(cfg, depth=dataclasses.replace(cfg.depth, height=50, width=50))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    for slots in ((0, 1, 6, 7), (0, 6)):  # more slots than the cloud samples (3), and fewer
        obs = obs0.replace(active=obs0.active & jnp.isin(jnp.arange(len(KINDS)), jnp.array(slots)))
        assert np.asarray(obs.active).any()
        assert cfg.for_slots(slots).depth.obstacle_kinds == tuple(KINDS[i] for i in slots)
        worlds = World(hf=hf, obstacles=obs, start=pos, goal=pos[:, :2], features=None)
        cut, every = (jax.jit(jax.vmap(make_sense_fn(cfg, s)))(worlds, pos, R, keys) for s in (slots, None))
        depth = [np.asarray(t.pop("depth")) for t in (cut, every)]
        chex.assert_trees_all_close(cut, every, atol=1e-5)  # points, mask, laser, d_obs
        assert np.mean(np.abs(depth[0] - depth[1]) <= 1e-4) >= 0.99
        assert (depth[1] < 10.0).mean() > 0.2


def test_sense_vmapped_shapes_and_no_retrace():
    cfg = SensorConfig.make(("depth", "points", "laser", "rgb"))
    worlds = _worlds((51, 52, 53), tilt=10.0)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(hf, obs, pos, R, keys):
        return jax.vmap(lambda *a: sense(cfg, *a))(hf, obs, pos, R, keys)

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    out = step(*worlds, keys)
    out = step(*jax.tree.map(lambda x: x[::-1], worlds), keys)
    chex.assert_shape(out["depth"], (3, 100, 100))
    chex.assert_shape(out["d_obs"], (3,))
    chex.assert_shape(out["points"], (3, 128, 3))
    chex.assert_shape(out["points_mask"], (3, 128))
    chex.assert_shape(out["laser"], (3, 10))
    chex.assert_shape(out["rgb"], (3, 100, 100, 3))
    chex.assert_type([out["depth"], out["d_obs"], out["points"], out["laser"], out["rgb"]], jnp.float32)
    # d_obs is the collision camera's (50 x 50) band, not this 100 x 100 image's: the collision
    # band test (test_collision_band_is_one_rule_for_every_modality) checks it against mj_ray
    assert np.all(np.asarray(out["d_obs"]) >= 0) and np.all(np.asarray(out["d_obs"]) <= cfg.collision.max_range)
