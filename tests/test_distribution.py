"""Scenario distributions (env/distribution.py): ranges, choices and mixtures drawn per episode."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.env import ScenarioError, load_scenario, make_env
from terranav_jax.env.distribution import sample_params, to_space
from terranav_jax.env.scenario import to_params

draw = jax.jit(jax.vmap(sample_params, in_axes=(0, None)))


def _draws(sc, n=2000, seed=0):
    return jax.device_get(draw(jax.random.split(jax.random.PRNGKey(seed), n), to_space(sc)))


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_plain_scenario_samples_exactly_its_own_params():
    sc = load_scenario("rugged_obstacle")
    assert sc.variants == ()
    want = to_params(sc)
    got = _draws(sc, n=16)
    for i in range(16):
        chex.assert_trees_all_equal(jax.tree.map(lambda a: a[i], got), want)


def test_ranges_and_choices_cover_their_values():
    sc = load_scenario("rugged_obstacle", {"max_steps": [300, 302], "placement.mode": ["corridor", "uniform"],
                                           "ground_level": [1.2, 1.8], "placement.spread": [2.0, 4.0]})
    assert sc.max_steps == 302 and len(sc.variants) == 1  # the loop is sized for the longest episode
    p = _draws(sc)
    assert set(np.unique(p.max_steps)) == {300, 301, 302}
    np.testing.assert_allclose(np.mean(p.corridor), 0.5, atol=0.05)
    assert 1.2 <= p.ground_level.min() and p.ground_level.max() <= 1.8
    np.testing.assert_allclose(np.mean(p.ground_level), 1.5, atol=0.02)
    assert np.corrcoef(p.ground_level, p.spread)[0, 1] < 0.1  # independent draws
    # keys that are ranges already (counts, radii) are left to the terrain generator
    np.testing.assert_array_equal(p.mounds[0], to_params(sc).mounds)


def test_a_mixture_draws_members_by_weight(tmp_path):
    _write(tmp_path, "long.yaml", "start_goal: {distance: [26.0, 30.0]}\nmax_steps: [450, 500]\n")
    path = _write(tmp_path, "mix.yaml", """
description: two members
mixture:
  - {scenario: rugged_obstacle, weight: 3}
  - {scenario: long.yaml, weight: 1, overrides: {placement.mode: uniform}}
""")
    sc = load_scenario(path)
    assert sc.name == "mix" and sc.max_steps == 500 and len(sc.variants) == 2
    np.testing.assert_allclose([w for w, _, _ in sc.variants], [0.75, 0.25])
    p = _draws(sc, n=4000)
    second = p.distance[:, 0] == 26.0
    np.testing.assert_allclose(second.mean(), 0.25, atol=0.03)
    assert np.all(p.corridor == ~second)  # the override reached its member only
    assert np.all(p.max_steps[~second] == 400) and np.all((p.max_steps[second] >= 450) & (p.max_steps[second] <= 500))
    # loader overrides reach every member
    assert load_scenario(path, {"max_steps": 50}).max_steps == 50


@pytest.mark.parametrize("text, key", [
    ("mixture: []\n", "mixture"),
    ("mixture: [{scenario: flat_open, weight: 0}]\n", r"mixture\[0\]\.weight"),
    ("mixture: [{scenario: flat_open, wieght: 1}]\n", r"mixture\[0\]\.wieght"),
    ("mixture: [{scenario: no_such_scene}]\n", r"mixture\[0\]"),
    ("mixture: [{scenario: flat_open}]\nmax_steps: 10\n", "max_steps"),
    ("mixture: [{scenario: flat_open}, {scenario: flat_open, overrides: {roughness.scales: [2.0]}}]\n",
     r"mixture\[1\]\.roughness\.scales"),
    ("mixture: [{scenario: flat_open, overrides: {max_steps: [9, 3]}}]\n", "max_steps"),
    ("placement: {spread: [1.0, 2.0, 3.0]}\n", r"placement\.spread"),
    ("start_goal: {mode: [random, random]}\n", r"start_goal\.mode"),
    ("name: [a, b]\n", "name"),
])
def test_bad_distributions_name_the_key(tmp_path, text, key):
    with pytest.raises(ScenarioError, match=key):
        load_scenario(_write(tmp_path, "bad.yaml", text))


def test_a_mixture_member_may_not_be_a_mixture(tmp_path):
    _write(tmp_path, "inner.yaml", "mixture: [{scenario: flat_open}]\n")
    with pytest.raises(ScenarioError, match="may not be a mixture"):
        load_scenario(_write(tmp_path, "outer.yaml", "mixture: [{scenario: inner.yaml}]\n"))


def test_reset_draws_each_episode_from_the_distribution(tmp_path):
    """A plain scenario's episodes are those of its own params (to float rounding: the two
    programs fuse differently); a mixture's worlds follow the member drawn for their key."""
    env = make_env("flat_obstacle")
    assert env.params is env.nominal_params  # a plain scenario's params as they are
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    a = reset(keys, to_space(env.scenario))  # the one-member space draws exactly those params
    b = reset(keys, env.params)
    chex.assert_trees_all_close(a.info["world"], b.info["world"], atol=1e-5, rtol=0)
    chex.assert_trees_all_close(a.data.qpos, b.data.qpos, atol=1e-5, rtol=0)
    path = _write(tmp_path, "mix.yaml", "mixture:\n  - {scenario: flat_obstacle}\n"
                  "  - {scenario: flat_obstacle, overrides: {start_goal.distance: [8.0, 8.0], max_steps: 77}}\n")
    mix = make_env(path)
    s = jax.jit(jax.vmap(mix.reset))(jax.random.split(jax.random.PRNGKey(4), 64))
    dist = jnp.linalg.norm(s.info["world"].goal - s.info["world"].start[:, :2], axis=1)
    short = np.asarray(s.info["params"].max_steps) == 77
    assert 0 < short.sum() < 64
    np.testing.assert_allclose(np.asarray(dist)[short], 8.0, atol=1e-3)
    lo, hi = load_scenario("flat_obstacle").start_goal.distance
    assert lo > 8.0 and np.all((np.asarray(dist)[~short] >= lo - 1e-3) & (np.asarray(dist)[~short] <= hi + 1e-3))
