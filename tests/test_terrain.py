"""Terrain generation: determinism, variety, valid and reachable starts and goals."""

from collections import deque

import jax
import numpy as np
import pytest

from terranav_jax.env import load_scenario, shipped_scenarios
from terranav_jax.env.model import ModelSpec
from terranav_jax.env.scenario import to_params
from terranav_jax.env.terrain import PITS, PONDS, generate
from terranav_jax.env.ugv_env import solid_distance
from terranav_jax.env.world import height_at

SPEC = ModelSpec()
K = 6


def _batch(name, seed=0, n=K):
    sc = load_scenario(name)
    gen = jax.jit(jax.vmap(lambda k: generate(k, to_params(sc), SPEC, sc.roughness.scales)))
    return sc, gen(jax.random.split(jax.random.PRNGKey(seed), n))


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


@pytest.mark.parametrize("name", ["rugged_obstacle", "test_d_pits_obstacles", "test_c_pit", "flat_obstacle"])
def test_start_free_and_goal_reachable(name):
    sc, worlds = _batch(name, seed=11)
    for i in range(K):
        blocked = _occupancy(worlds, i, sc)
        s, g = _cell(np.asarray(worlds.start[i])), _cell(np.asarray(worlds.goal[i]))
        assert not blocked[s] and not blocked[g]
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
        assert seen[g], f"{name} world {i}: goal not reachable"


def test_every_shipped_scenario_loads_and_generates():
    names = shipped_scenarios()
    for required in ("flat_open", "flat_obstacle", "rugged_open", "rugged_obstacle", "test_a_boulders",
                     "test_b_boulders_obstacles", "test_c_pit", "test_d_pits_obstacles", "test_e_novel_pits"):
        assert required in names
    for name in names:
        sc, worlds = _batch(name, n=2)
        assert np.isfinite(np.asarray(worlds.hf.z)).all(), name
