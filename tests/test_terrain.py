"""Terrain generation: determinism, variety, valid and reachable starts and goals."""

import functools
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.env import load_scenario, make_env, shipped_scenarios
from terranav_jax.env.model import ModelSpec
from terranav_jax.env.scenario import solid_slots, to_params
from terranav_jax.env.terrain import PITS, generate
from terranav_jax.env.world import solid_distance
from terranav_jax.env.world import height_at

SPEC = ModelSpec()
K = 6


@functools.lru_cache(maxsize=None)
def _generator(scales):
    """One compile per roughness wavelengths: the scenario's numbers are traced arguments."""
    return jax.jit(jax.vmap(lambda k, params: generate(k, params, SPEC, scales), in_axes=(0, None)))


def _batch(name, seed=0, n=K, overrides=None):
    sc = load_scenario(name, overrides)
    gen = _generator(tuple(sc.roughness.scales))
    return sc, gen(jax.random.split(jax.random.PRNGKey(seed), n), to_params(sc))


@pytest.fixture(scope="module")
def rugged():
    return _batch("rugged_obstacle")


def test_same_key_same_world_different_keys_differ(rugged):
    sc, worlds = rugged
    _, again = _batch("rugged_obstacle")
    np.testing.assert_array_equal(np.asarray(worlds.hf.z), np.asarray(again.hf.z))
    z = np.asarray(worlds.hf.z)
    for i in range(1, K):
        assert np.abs(z[i] - z[0]).mean() > 0.05
    starts = np.asarray(worlds.start)
    assert len(np.unique(np.round(starts[:, :2], 2), axis=0)) == K


def test_terrain_has_the_features_the_scenario_asks_for(rugged):
    sc, worlds = rugged
    z = np.asarray(worlds.hf.z)
    assert z.min() >= 0.0 and z.max() <= SPEC.z_max
    feats = np.asarray(worlds.features)
    for i in range(K):
        pits = feats[i, PITS][feats[i, PITS, :, 5] > 0]
        assert len(pits) <= sc.pits.count[1]  # some may be dropped near the start or goal
        hf = jax.tree.map(lambda a: a[i], worlds.hf)
        for x, y, r, depth, aspect, _ in pits:
            floor = float(height_at(hf, x, y))
            ring = [float(height_at(hf, x + 1.3 * r * aspect * np.cos(a), y + 1.3 * r / aspect * np.sin(a)))
                    for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
            assert floor < np.mean(ring) - 0.5 * depth  # a real depression below its rim
        assert np.asarray(worlds.obstacles.active[i]).sum() >= 1


def test_goal_distance_and_inside_margin(rugged):
    sc, worlds = rugged
    start, goal = np.asarray(worlds.start), np.asarray(worlds.goal)
    dist = np.linalg.norm(goal - start[:, :2], axis=1)
    lo, hi = sc.start_goal.distance
    assert np.all(dist >= lo - 1e-4) and np.all(dist <= hi + 1e-4)
    lim = SPEC.half_x - sc.start_goal.margin + 1e-4
    assert np.all(np.abs(start[:, :2]) <= lim) and np.all(np.abs(goal) <= lim)


def _occupancy(world, i, sc):
    """Cells a 0.4 m-radius vehicle cannot use: solids, pit and pond interiors, boulders."""
    hf = jax.tree.map(lambda a: a[i], world.hf)
    z = np.asarray(hf.z)
    gx = np.linspace(-SPEC.half_x, SPEC.half_x, SPEC.ncol)
    gy = np.linspace(-SPEC.half_y, SPEC.half_y, SPEC.nrow)
    X, Y = np.meshgrid(gx, gy)
    blocked = np.zeros_like(z, bool)
    feats = np.asarray(world.features[i])
    for kind in range(4):
        for x, y, r, amount, asp, on in feats[kind]:
            if on > 0 and (kind != 0):  # slopes are drivable
                blocked |= ((X - x) / asp) ** 2 + ((Y - y) * asp) ** 2 < (r + 0.4) ** 2
    obst = jax.tree.map(lambda a: a[i], world.obstacles)
    pts = np.stack([X.ravel(), Y.ravel()], 1)
    d = np.asarray(jax.vmap(lambda p: solid_distance(obst, p).min())(pts)).reshape(z.shape)
    blocked |= d < 0.4
    return blocked


def _cell(p):
    c = int(round((p[0] + SPEC.half_x) / (2 * SPEC.half_x) * (SPEC.ncol - 1)))
    r = int(round((p[1] + SPEC.half_y) / (2 * SPEC.half_y) * (SPEC.nrow - 1)))
    return r, c


def _reachable(blocked, s, g):
    seen = np.zeros_like(blocked)
    queue = deque([s])
    seen[s] = True
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < blocked.shape[0] and 0 <= cc < blocked.shape[1] and not seen[rr, cc] and not blocked[rr, cc]:
                seen[rr, cc] = True
                queue.append((rr, cc))
    return seen[g]


@pytest.mark.parametrize("name", ["rugged_obstacle", "test_d_pits_obstacles", "test_c_pit", "flat_obstacle"])
def test_start_free_and_goal_reachable(name):
    sc, worlds = _batch(name, seed=11)
    for i in range(K):
        blocked = _occupancy(worlds, i, sc)
        s, g = _cell(np.asarray(worlds.start[i])), _cell(np.asarray(worlds.goal[i]))
        assert not blocked[s] and not blocked[g]
        assert _reachable(blocked, s, g), f"{name} world {i}: goal not reachable"


def test_centreline_lanes_share_one_terrain():
    """Table V's centreline protocol: one reset key, lanes 0..P-1 -> P starts on ONE terrain,
    every start and goal free and connected; lane -1 draws a lane from the key."""
    sc = load_scenario("test_d_pits_obstacles", {"start_goal.mode": "centreline", "start_goal.centreline_points": 5})
    params = to_params(sc)
    lanes = [jnp.asarray(lane, jnp.int32) for lane in range(5)]
    gen = _generator(tuple(sc.roughness.scales))
    same_key = jnp.broadcast_to(jax.random.PRNGKey(3), (K, 2))  # K = the other tests' batch: no new compile
    per_lane = [gen(same_key, params.replace(lane=lane)) for lane in lanes]
    worlds = jax.tree.map(lambda *xs: jnp.stack([x[0] for x in xs]), *per_lane)
    for leaf in jax.tree.leaves((worlds.hf, worlds.obstacles, worlds.features)):
        leaf = np.asarray(leaf)
        np.testing.assert_array_equal(leaf, np.broadcast_to(leaf[0], leaf.shape))  # same terrain
    start, goal = np.asarray(worlds.start), np.asarray(worlds.goal)
    assert np.all(np.diff(start[:, 1]) > 0.5)  # five distinct lanes, in order
    np.testing.assert_allclose(start[:, 0], start[0, 0])
    np.testing.assert_allclose(goal[:, 1], start[:, 1], atol=1e-6)
    np.testing.assert_allclose(start[:, 2], 0.0, atol=1e-6)
    assert np.asarray(worlds.features[:, :, :, 5]).sum() > 0  # the terrain has features at all
    for i in range(5):
        blocked = _occupancy(worlds, i, sc)
        s, g = _cell(start[i]), _cell(goal[i])
        assert not blocked[s] and not blocked[g], f"lane {i}: start or goal inside a feature"
        assert _reachable(blocked, s, g), f"lane {i}: goal not reachable"
    ys = np.concatenate([np.asarray(gen(jax.random.split(jax.random.PRNGKey(i), K), params).start[:, 1])
                         for i in range(4)])
    assert 3 <= np.unique(ys.round(3)).size <= 5 and np.isin(ys.round(3), start[:, 1].round(3)).all()


def test_every_shipped_scenario_loads_and_generates():
    names = shipped_scenarios()
    for required in ("flat_open", "flat_obstacle", "rugged_open", "rugged_obstacle", "test_a_boulders",
                     "test_b_boulders_obstacles", "test_c_pit", "test_d_pits_obstacles", "test_e_novel_pits"):
        assert required in names
    for name in names:
        sc, worlds = _batch(name)
        assert np.isfinite(np.asarray(worlds.hf.z)).all(), name


def test_scenes_fill_only_their_scenarios_solid_slots():
    """`scenario.solid_slots` is the set of obstacle slots a scenario's scenes can fill (the
    env's sensors look at those only): 256 rugged_obstacle worlds fill exactly those slots, a
    scene without solids none, and a distribution's worlds stay within its own."""
    sc, worlds = _batch("rugged_obstacle", seed=5, n=256)
    slots = solid_slots(sc, SPEC.n_cylinders, SPEC.n_boxes)
    assert slots == (0, 1, 2, 3, 6, 7)  # pillars 1-2 and trunks 0-2 in cylinder slots, boxes 1-2
    assert tuple(np.nonzero(np.asarray(worlds.obstacles.active).any(0))[0]) == slots
    assert solid_slots(load_scenario("rugged_open"), SPEC.n_cylinders, SPEC.n_boxes) == ()
    mix = make_env("train_mixed")
    assert len(mix.solid_slots) < SPEC.n_obstacles
    active = np.asarray(jax.jit(jax.vmap(mix.reset))(jax.random.split(jax.random.PRNGKey(6), 64)).info["world"].obstacles.active)
    assert active.any() and set(np.nonzero(active.any(0))[0]) <= set(mix.solid_slots)
