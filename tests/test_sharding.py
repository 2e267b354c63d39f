"""Data-parallel training over several devices (terranav_jax.train.sharding).

The pytest process has initialised JAX with one CPU device, so the multi-device checks run
in a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=2 (two host devices,
the same code path a multi-GPU machine takes). It trains a tiny pose-only stage for two
chunks sharded over 2 devices and unsharded on 1 device and compares everything.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    r'''
    import json, sys, warnings
    import chex
    import jax
    import numpy as np

    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    assert len(jax.devices()) == 2, jax.devices()

    from terranav_jax.train import sharding
    from terranav_jax.train.config import build_config, net_config, validate
    from terranav_jax.train.dqn import make_train

    CHUNK = 6
    cfg = build_config({
        "name": "tiny", "out_dir": "/tmp/unused",
        "net": {"pose_hidden": [8, 16], "lstm_hidden": 16, "head_hidden": 16},
        "defaults": {"scenario": "flat_open", "scenario_overrides": {"max_steps": 12},
                     "modalities": ["pose"], "reward": "R1", "num_envs": 4, "resets_per_step": 1,
                     "chunk_iterations": CHUNK, "iterations": 2 * CHUNK, "batch_size": 16,
                     "learning_starts": 8, "buffer_size": 4 * 64, "target_period": 4,
                     "eval_episodes": 0, "checkpoint_every": CHUNK},
        "stages": [{"name": "a"}],
    })
    validate(cfg)
    stage = cfg.stages[0]
    net_cfg = net_config(cfg, stage)
    out = {}

    # errors and the automatic choice (no compile)
    try:
        sharding.resolve_devices(3, 2)
        out["odd_error"] = None
    except ValueError as e:
        out["odd_error"] = str(e)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out["auto_odd"] = sharding.resolve_devices(3, "auto")
        out["auto_odd_warned"] = any("not divisible" in str(x.message) for x in w)
    out["auto_even"] = len(sharding.resolve_devices(4, "auto") or [])

    def run(devices):
        chex.clear_trace_counter()  # chunk asserts one trace per trainer; this makes two
        trainer = make_train(stage, net_cfg, devices=devices)
        state = trainer.init_state(jax.random.PRNGKey(0))
        ms = []
        for _ in range(2):
            state, m = trainer.chunk(state)
            ms.append(jax.device_get(m))
        return trainer, state, {k: np.concatenate([m[k] for m in ms]) for k in ms[0]}

    t1, s1, m1 = run(None)
    t2, s2, m2 = run("auto")
    out["mesh_devices"] = int(t2.mesh.devices.size)
    out["unsharded_mesh"] = t1.mesh is None
    qpos = s2.env.data.qpos
    out["env_spec"] = list(qpos.sharding.spec)
    out["env_devices"] = sharding.device_count(qpos)
    out["env_shard_shapes"] = sorted(tuple(s.data.shape) for s in qpos.addressable_shards)
    out["buffer_spec"] = list(s2.buffer.action.sharding.spec)
    out["buffer_shard_shapes"] = sorted(tuple(s.data.shape) for s in s2.buffer.action.addressable_shards)
    out["params_replicated"] = all(x.sharding.is_fully_replicated for x in jax.tree.leaves(s2.params))
    out["iteration"] = [int(s1.iteration), int(s2.iteration)]
    out["grad_steps"] = [int(s1.grad_steps), int(s2.grad_steps)]

    h1, h2 = jax.device_get(s1), jax.device_get(s2)
    mism, diff = [], {}
    # learner state: tight. The env: its observable state (float reassociation in the MJX
    # solver makes internals such as constraint forces differ more, and drift is chaotic).
    env_view = lambda h: {"obs": h.env.obs, "qpos": h.env.data.qpos, "qvel": h.env.data.qvel,
                          "reward": h.env.reward, "done": h.env.done, "step": h.env.info["step"]}
    groups = {k: (getattr(h1, k), getattr(h2, k), 1e-4, 1e-5) for k in ("params", "target_params", "opt_state")}
    groups["env"] = (env_view(h1), env_view(h2), 1e-3, 1e-3)
    groups["buffer"] = (h1.buffer, h2.buffer, 1e-3, 1e-3)
    for name, (ta, tb, rtol, atol) in groups.items():
        la, lb = jax.tree.leaves(ta), jax.tree.leaves(tb)
        assert len(la) == len(lb)
        for i, (a, b) in enumerate(zip(la, lb)):
            a, b = np.asarray(a), np.asarray(b)
            if a.dtype.kind in "biu" or a.dtype == bool:
                ok = np.array_equal(a, b)
            else:
                ok = np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True)
            if not ok:
                mism.append(f"{name}[{i}] {a.shape}")
            if a.dtype.kind == "f":
                diff[name] = max(diff.get(name, 0.0), float(np.nanmax(np.abs(a - b), initial=0.0)))
    for k in m1:
        a, b = np.asarray(m1[k]), np.asarray(m2[k])
        ok = np.array_equal(a, b) if a.dtype == bool else np.allclose(a, b, rtol=1e-4, atol=1e-5, equal_nan=True)
        if not ok:
            mism.append(f"metrics.{k}")
    out["mismatches"], out["max_abs_diff"] = mism, diff
    out["loss"] = [np.nan_to_num(m1["loss"], nan=-1).tolist(), np.nan_to_num(m2["loss"], nan=-1).tolist()]
    out["finite_losses"] = int(np.isfinite(m2["loss"]).sum())
    out["episodes"] = int(m2["episode_done"].sum())

    # a restored (host) state goes back onto the mesh through trainer.shard
    back = t2.shard(h2)
    out["reshard_spec"] = list(back.env.data.qpos.sharding.spec)
    back, _ = t2.chunk(back)
    out["after_reshard_iteration"] = int(back.iteration)
    print("RESULT " + json.dumps(out))
    '''
)


@pytest.fixture(scope="module")
def result():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env.setdefault("MUJOCO_GL", "egl")
    cache = REPO / ".cache" / "jax"
    cache.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(cache)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"subprocess failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    return json.loads(lines[-1][len("RESULT "):])


def test_num_envs_must_divide_over_devices(result):
    assert result["odd_error"] and "not divisible" in result["odd_error"]
    assert result["auto_odd"] is None and result["auto_odd_warned"]  # auto: falls back to one device
    assert result["auto_even"] == 2


def test_state_is_sharded_over_two_devices(result):
    assert result["unsharded_mesh"] and result["mesh_devices"] == 2
    assert result["env_spec"] == ["data"] and result["env_devices"] == 2
    nq = result["env_shard_shapes"][0][1]
    assert result["env_shard_shapes"] == [[2, nq], [2, nq]]  # 4 envs -> 2 per device
    assert result["buffer_spec"] == [None, "data"]  # replay rows are (T, N)
    rows = result["buffer_shard_shapes"][0][0]
    assert result["buffer_shard_shapes"] == [[rows, 2], [rows, 2]]
    assert result["params_replicated"]
    assert result["reshard_spec"] == ["data"] and result["after_reshard_iteration"] == 18


def test_sharded_training_matches_one_device(result):
    assert result["iteration"] == [12, 12]
    assert result["grad_steps"][0] == result["grad_steps"][1] > 0
    assert result["finite_losses"] > 0  # it learned
    assert result["mismatches"] == [], result["mismatches"]
    assert result["loss"][0] == pytest.approx(result["loss"][1], rel=1e-4, abs=1e-5)
