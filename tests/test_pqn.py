"""PQN (train/pqn.py): lambda-returns against a direct sum, the trainer's chunk (one compile,
gradient steps per rollout, frozen modules untouched), a stage through the runner after a DQN
stage with an exact resume, LayerNorm in the policy, and config errors.

Compiles are the cost: the file compiles one PQN chunk (tests/tiny.py's env and network, pose
loaded and frozen); the DQN stage before it is the suite's shared tiny trainer."""

from __future__ import annotations

import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.nets import NetConfig, init_params
from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train.config import ConfigError
from terranav_jax.train.learners import make_trainer
from terranav_jax.train.pqn import PQNState, lambda_returns
from terranav_jax.train.resolve import net_config
from terranav_jax.train.run import StopFlag, run_stage

from tiny import CHUNK, tiny_config

ROLLOUT = 3  # two rollouts per chunk of tiny.CHUNK = 6 iterations
PQN = {"algorithm": "pqn", "rollout_length": ROLLOUT, "epochs": 2, "minibatches": 2}
# stage a: tests/tiny.py's DQN stage (the suite's shared trainer); stage b: PQN on a's modules
STAGES = [{"name": "a"}, {"name": "b", "learner": PQN, "transfer": {"load": {"pose": "a", "policy": "a"},
                                                                       "freeze": ["pose"]}}]


@pytest.fixture(scope="module")
def pqn(tiny_trainer, tmp_path_factory):
    """(config of stages a and b, the DQN trainer of a, the PQN trainer of b)."""
    cfg = tiny_config(tmp_path_factory.mktemp("pqn"), stages=STAGES)
    _, dqn_trainer = tiny_trainer
    assert cfg.stages[0] == dqn_trainer.stage
    return cfg, dqn_trainer, make_trainer(cfg.stages[1], net_config(cfg, cfg.stages[1]))


def direct_lambda_returns(r, d, q, gamma, lam):
    """G_t as the lambda-weighted mix of n-step returns, summed term by term (no recursion)."""
    T = len(r)
    out = np.zeros(T)
    for t in range(T):
        def n_step(n):  # n-step return from t: n rewards, then bootstrap q[t+n-1], cut at a done
            g, disc = 0.0, 1.0
            for k in range(t, t + n):
                g += disc * r[k]
                if d[k]:
                    return g
                disc *= gamma
            return g + disc * q[t + n - 1]

        horizon = T - t
        mix = sum((1 - lam) * lam ** (n - 1) * n_step(n) for n in range(1, horizon))
        out[t] = mix + lam ** (horizon - 1) * n_step(horizon)
    return out


@pytest.mark.parametrize("lam", [0.0, 0.65, 1.0])
def test_lambda_returns_are_the_lambda_mix_of_n_step_returns(lam):
    rng = np.random.default_rng(0)
    T, N = 7, 3
    r = rng.normal(size=(T, N)).astype(np.float32)
    d = rng.random((T, N)) < 0.25
    q = rng.normal(size=(T, N)).astype(np.float32)
    g = np.asarray(lambda_returns(jnp.asarray(r), jnp.asarray(d), jnp.asarray(q), 0.9, lam))
    chex.assert_shape(g, (T, N))
    for n in range(N):
        np.testing.assert_allclose(g[:, n], direct_lambda_returns(r[:, n], d[:, n], q[:, n], 0.9, lam),
                                   rtol=1e-5, atol=1e-5)
    if lam == 0.0:  # one-step targets
        np.testing.assert_allclose(g, r + 0.9 * (1 - d) * q, rtol=1e-6)


def test_pqn_chunks_learn_every_rollout_without_retracing(pqn):
    _, _, trainer = pqn
    params = init_params(trainer.net_cfg, jax.random.PRNGKey(1))
    state = trainer.init_state(jax.random.PRNGKey(0), params)
    assert isinstance(state, PQNState) and not hasattr(state, "buffer")
    assert set(state.params) == {"policy"} and set(state.frozen) == {"pose"} and trainer.cached == ("pose",)
    metrics = []
    for _ in range(2):
        state, m = trainer.chunk(state)
        metrics.append(jax.device_get(m))
    assert trainer.chunk._cache_size() == 1
    assert int(state.iteration) == 2 * CHUNK
    rollouts = 2 * CHUNK // ROLLOUT
    assert int(state.grad_steps) == rollouts * PQN["epochs"] * PQN["minibatches"]
    chex.assert_shape(metrics[0]["loss"], (CHUNK,))
    chex.assert_shape(metrics[0]["episode_done"], (CHUNK, 4))
    updated = np.concatenate([m["updated"] for m in metrics])
    np.testing.assert_array_equal(updated, np.arange(2 * CHUNK) % ROLLOUT == ROLLOUT - 1)
    loss = np.concatenate([m["loss"] for m in metrics])
    assert np.isfinite(loss[updated]).all() and np.isnan(loss[~updated]).all()
    chex.assert_trees_all_equal(jax.device_get(state.frozen["pose"]), jax.device_get(params["pose"]))
    changed = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(jax.device_get(state.params["policy"])),
                                                        jax.tree.leaves(jax.device_get(params["policy"])))]
    assert any(changed)


def test_a_pqn_stage_after_a_dqn_stage_freezes_what_it_loads_and_resumes_exactly(pqn, tmp_path):
    cfg, dqn_trainer, trainer = pqn
    full, parts = tmp_path / "full", tmp_path / "parts"
    assert not run_stage(full, cfg, 0, StopFlag(), progress=False, trainer=dqn_trainer).get("interrupted")
    shutil.copytree(full, parts)  # stage a's result in both runs
    assert not run_stage(full, cfg, 1, StopFlag(), progress=False, trainer=trainer).get("interrupted")
    a, b = ckpt_lib.load_params(full / "a"), ckpt_lib.load_params(full / "b")
    chex.assert_trees_all_equal(a["pose"], b["pose"])
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a["policy"]), jax.tree.leaves(b["policy"])))

    stop = StopFlag()
    stop.requested = True  # as if Ctrl-C came during the first chunk: save after it and return
    out = run_stage(parts, cfg, 1, stop, progress=False, trainer=trainer)
    assert out["interrupted"] and out["iteration"] == CHUNK
    assert not run_stage(parts, cfg, 1, StopFlag(), progress=False, trainer=trainer).get("interrupted")
    like = jax.device_get(trainer.init_state(jax.random.PRNGKey(0), init_params(trainer.net_cfg, jax.random.PRNGKey(0))))
    s_full, _ = ckpt_lib.StageCheckpointer(full / "b").restore(like)
    s_parts, _ = ckpt_lib.StageCheckpointer(parts / "b").restore(like)
    assert int(s_parts.iteration) == 2 * CHUNK
    chex.assert_trees_all_equal(s_full, s_parts)


def test_layer_norm_adds_norms_to_the_policy_and_changes_nothing_else():
    small = dict(modalities=("pose",), pose_hidden=(8, 16), lstm_hidden=16, head_hidden=16)
    for use_lstm in (True, False):
        plain = init_params(NetConfig(**small, use_lstm=use_lstm), jax.random.PRNGKey(0))
        normed = init_params(NetConfig(**small, use_lstm=use_lstm, layer_norm=True), jax.random.PRNGKey(0))
        added = set(normed["policy"]) - set(plain["policy"])
        assert added == {"value_hidden_norm", "advantage_hidden_norm"} | (set() if use_lstm else {"trunk_norm"})
        chex.assert_trees_all_equal(normed["pose"], plain["pose"])


def test_pqn_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"learner\.rollout_length: collection\.chunk_iterations \(6\)"):
        tiny_config(tmp_path, algorithm="pqn", rollout_length=4)
    with pytest.raises(ConfigError, match=r"learner\.minibatches: must divide"):
        tiny_config(tmp_path, algorithm="pqn", rollout_length=3, minibatches=5)
    with pytest.raises(ConfigError, match=r"learner\.algorithm"):
        tiny_config(tmp_path, algorithm="ppo")
    normed = [{"name": "a"}, {"name": "b", "net": {"layer_norm": True}, "transfer": {"load": {"policy": "a"}}}]
    with pytest.raises(ConfigError, match=r"load\.policy: stage 'a' has net\.layer_norm False, here True"):
        tiny_config(tmp_path, stages=normed)
