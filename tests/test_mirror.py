"""The task's left-right mirror (terranav_jax.mirror): the mirror of an observation and of an
action, and a mirrored policy whose Q obeys Q(mirror(s), mirror(a)) = Q(s, a) where the
network's own does not."""

import chex
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.actions import lattice_actions
from terranav_jax.mirror import MIRROR_SUFFIX, mirror_observation, mirror_permutation, mirror_transitions, mirrored
from terranav_jax.nets import QNetwork, get_preset
from terranav_jax.policies import Policy
from tests.test_nets import fake_params, random_obs


def every_observation(batch=2, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "pose": jnp.asarray(rng.normal(size=(batch, 4, 4)), jnp.float32),
        "depth": jnp.asarray(rng.uniform(0.1, 10.0, (batch, 4, 6, 5)), jnp.float32),
        "points": jnp.asarray(rng.normal(size=(batch, 16, 3)), jnp.float32),
        "points_mask": jnp.asarray(rng.random((batch, 16)) < 0.8),
        "laser": jnp.asarray(rng.uniform(0.1, 10.0, (batch, 9)), jnp.float32),
        "rgb": jnp.asarray(rng.random((batch, 6, 5, 3)), jnp.float32),
    }


def test_the_mirror_reflects_each_observation_and_twice_is_the_identity():
    obs = every_observation()
    m = mirror_observation(obs)
    chex.assert_trees_all_close(mirror_observation(m), obs)
    np.testing.assert_array_equal(m["pose"][..., [0, 2]], obs["pose"][..., [0, 2]])  # distance, speed
    np.testing.assert_array_equal(m["pose"][..., [1, 3]], -obs["pose"][..., [1, 3]])  # bearing, yaw rate
    np.testing.assert_array_equal(m["depth"][..., 0], obs["depth"][..., -1])  # left column <-> right
    np.testing.assert_array_equal(m["rgb"][..., 0, :], obs["rgb"][..., -1, :])
    np.testing.assert_array_equal(m["points"][..., 1], -obs["points"][..., 1])
    np.testing.assert_array_equal(m["points"][..., [0, 2]], obs["points"][..., [0, 2]])
    np.testing.assert_array_equal(m["points_mask"], obs["points_mask"])
    np.testing.assert_array_equal(m["laser"][..., 0], obs["laser"][..., -1])


def test_an_observation_without_a_known_mirror_is_named():
    with pytest.raises(KeyError, match="'heat'"):
        mirror_observation({"pose": jnp.zeros((1, 4, 4)), "heat": jnp.zeros((1, 3))})


def test_each_action_maps_to_its_turn_negated_twin():
    a = lattice_actions()
    perm = mirror_permutation(a)
    np.testing.assert_allclose(a[perm], a * np.array([1.0, -1.0]), atol=1e-6)
    np.testing.assert_array_equal(perm[perm], np.arange(len(a)))  # an involution
    straight = int(np.flatnonzero((a[:, 0] == 1.0) & (a[:, 1] == 0.0))[0])
    assert perm[straight] == straight
    with pytest.raises(ValueError, match=r"\(0.5, 0.3\) has no \(0.5, -0.3\)"):
        mirror_permutation(np.array([[1.0, 0.0], [0.5, 0.3]]))


def test_the_mirrored_policy_is_mirror_equivariant_where_the_network_is_not():
    actions = lattice_actions()
    cfg = get_preset("cpu", num_actions=len(actions), image_size=(26, 26), num_points=16)
    net = QNetwork(cfg)
    params = fake_params(cfg, seed=3)
    obs = random_obs(cfg, (3,), seed=1)
    obs["points"] = obs["points"] - 1.25  # points on both sides of the vehicle

    def greedy(p, o, key, acts):
        return net.apply({"params": p}, o)

    base = Policy(name="greedy", variant="pose_image_point", apply=greedy, params=params, cache_key=("t",))
    sym = mirrored(base, actions)
    assert sym.mirror and not base.mirror and sym.cache_key != base.cache_key
    perm = mirror_permutation(actions)
    mobs = mirror_observation(obs)
    q, qm = sym.apply(params, obs, None, actions), sym.apply(params, mobs, None, actions)
    chex.assert_shape(q, (3, len(actions)))
    chex.assert_trees_all_close(qm[:, perm], q, atol=1e-5)
    # the network alone has no such symmetry, so the test above can fail
    b, bm = greedy(params, obs, None, actions), greedy(params, mobs, None, actions)
    assert float(jnp.max(jnp.abs(bm[:, perm] - b))) > 1e-3
    chex.assert_trees_all_close(q, 0.5 * (b + bm[:, perm]), atol=1e-5)


def replay_batch(b=64, seed=1):
    """A replay batch as the learner samples it (observations keyed by module, raw frames)."""
    rng = np.random.default_rng(seed)
    obs = lambda: {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)), jnp.float32),  # noqa: E731
                   "image": jnp.asarray(rng.uniform(0.1, 10.0, (b, 4, 6, 5)), jnp.float32),
                   "point": jnp.asarray(rng.normal(size=(b, 16, 3)), jnp.float32)}
    return {"obs": obs(), "next_obs": obs(), "action": jnp.asarray(rng.integers(0, 27, b), jnp.int32),
            "reward": jnp.asarray(rng.normal(size=b), jnp.float32), "done": jnp.asarray(rng.random(b) < 0.3)}


def test_mirrored_transitions_reflect_the_same_transitions_in_obs_next_obs_and_action():
    import jax

    batch = replay_batch()
    perm = mirror_permutation(lattice_actions())
    key = jax.random.PRNGKey(0)
    chex.assert_trees_all_close(mirror_transitions(batch, key, 0.0, perm), batch)  # p = 0: as sampled
    every = mirror_transitions(batch, key, 1.0, perm)
    for part in ("obs", "next_obs"):
        np.testing.assert_array_equal(every[part]["pose"], mirror_observation({"pose": batch[part]["pose"]})["pose"])
        np.testing.assert_array_equal(every[part]["image"], batch[part]["image"][..., ::-1])  # (B, frames, H, W)
        np.testing.assert_array_equal(every[part]["point"][..., 1], -batch[part]["point"][..., 1])
    np.testing.assert_array_equal(every["action"], perm[np.asarray(batch["action"])])
    for k in ("reward", "done"):  # the mirrored world's transition has the same reward and ending
        np.testing.assert_array_equal(every[k], batch[k])
    half = mirror_transitions(batch, key, 0.5, perm)
    flipped = np.asarray(half["obs"]["pose"][:, 0, 1] != batch["obs"]["pose"][:, 0, 1])
    assert 0.2 < flipped.mean() < 0.8
    for part in ("obs", "next_obs"):  # one draw per transition, shared by its parts
        np.testing.assert_array_equal(np.asarray(half[part]["image"] != batch[part]["image"]).any((1, 2, 3)), flipped)
    np.testing.assert_array_equal(np.asarray(half["action"]) != np.asarray(batch["action"]),
                                  flipped & (perm[np.asarray(batch["action"])] != np.asarray(batch["action"])))


def test_stored_mirror_features_replace_a_frozen_modules_features():
    """A module with a `~mirror` twin (a frozen encoder's features of the mirrored frame) takes the
    twin, whose key then leaves the batch; a raw module beside it is reflected."""
    import jax

    batch = replay_batch(b=8)
    rng = np.random.default_rng(2)
    for part in ("obs", "next_obs"):
        feats = {k: jnp.asarray(rng.normal(size=(8, 4, 5)), jnp.float32) for k in ("image", "image" + MIRROR_SUFFIX)}
        batch[part] = {**batch[part], **feats}
    out = mirror_transitions(batch, jax.random.PRNGKey(0), 1.0, mirror_permutation(lattice_actions()))
    for part in ("obs", "next_obs"):
        assert set(out[part]) == {"pose", "image", "point"}
        np.testing.assert_array_equal(out[part]["image"], batch[part]["image" + MIRROR_SUFFIX])
        np.testing.assert_array_equal(out[part]["point"][..., 1], -batch[part]["point"][..., 1])
