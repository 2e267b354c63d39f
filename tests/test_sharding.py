"""Data-parallel training over several devices (terranav_jax.train.sharding).

The pytest process has initialised JAX with one CPU device, so the sharded run happens in a
subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=2 (two host devices, the
same code path a multi-GPU machine takes). It trains the suite's tiny stage (tests/tiny.py)
for two chunks sharded over 2 devices and writes its state and metrics to a file; the test
compares them with the same two chunks on one device in this process (the session's shared
tiny trainer, so the one-device program is compiled once for the whole suite).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny import CHUNK, tiny_data

from terranav_jax.train import checkpoint as ckpt_lib

REPO = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    r'''
    import json, sys, warnings
    import jax
    import numpy as np

    cache, config_json, out_npz = sys.argv[1:4]
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    assert len(jax.devices()) == 2, jax.devices()

    from terranav_jax.train import checkpoint as ckpt_lib
    from terranav_jax.train import sharding
    from terranav_jax.train.config import build_config
    from terranav_jax.train.resolve import net_config
    from terranav_jax.train.validate import validate
    from terranav_jax.train.dqn import make_train

    cfg = build_config(json.loads(config_json))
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

    trainer = make_train(stage, net_cfg, devices="auto")
    state = trainer.init_state(jax.random.PRNGKey(0))
    ms = []
    for _ in range(2):
        state, m = trainer.chunk(state)
        ms.append(jax.device_get(m))
    metrics = {k: np.concatenate([m[k] for m in ms]) for k in ms[0]}
    out["mesh_devices"] = int(trainer.mesh.devices.size)
    qpos = state.env.env.data.qpos
    out["env_spec"] = list(qpos.sharding.spec)
    out["env_devices"] = sharding.device_count(qpos)
    out["env_shard_shapes"] = sorted(tuple(s.data.shape) for s in qpos.addressable_shards)
    out["buffer_spec"] = list(state.buffer.action.sharding.spec)
    out["buffer_shard_shapes"] = sorted(tuple(s.data.shape) for s in state.buffer.action.addressable_shards)
    out["params_replicated"] = all(x.sharding.is_fully_replicated for x in jax.tree.leaves(state.params))
    host = jax.device_get(state)
    np.savez(out_npz, **{"state/" + k: np.asarray(v) for k, v in ckpt_lib.flatten(host).items()},
             **{"metrics/" + k: v for k, v in metrics.items()})

    # a restored (host) state goes back onto the mesh through trainer.shard
    back = trainer.shard(host)
    out["reshard_spec"] = list(back.env.env.data.qpos.sharding.spec)
    back, _ = trainer.chunk(back)
    out["after_reshard_iteration"] = int(back.iteration)
    print("RESULT " + json.dumps(out))
    '''
)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env.setdefault("MUJOCO_GL", "egl")
    cache = Path(jax.config.jax_compilation_cache_dir)  # conftest's
    d = tmp_path_factory.mktemp("sharded")
    npz = d / "sharded.npz"
    config = json.dumps(tiny_data(d))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(cache), config, str(npz)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"subprocess failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(lines[-1][len("RESULT "):]), arrays


@pytest.fixture(scope="module")
def one_device(tiny_trainer):
    """The same two chunks, unsharded, in this (one-device) process."""
    _, trainer = tiny_trainer
    assert trainer.mesh is None
    state = trainer.init_state(jax.random.PRNGKey(0))
    ms = []
    for _ in range(2):
        state, m = trainer.chunk(state)
        ms.append(jax.device_get(m))
    return jax.device_get(state), {k: np.concatenate([m[k] for m in ms]) for k in ms[0]}


def test_num_envs_must_divide_over_devices(result):
    out, _ = result
    assert out["odd_error"] and "not divisible" in out["odd_error"]
    assert out["auto_odd"] is None and out["auto_odd_warned"]  # auto: falls back to one device
    assert out["auto_even"] == 2


def test_state_is_sharded_over_two_devices(result):
    out, _ = result
    assert out["mesh_devices"] == 2
    assert out["env_spec"] == ["data"] and out["env_devices"] == 2
    nq = out["env_shard_shapes"][0][1]
    assert out["env_shard_shapes"] == [[2, nq], [2, nq]]  # 4 envs -> 2 per device
    assert out["buffer_spec"] == [None, "data"]  # replay rows are (T, N)
    rows = out["buffer_shard_shapes"][0][0]
    assert out["buffer_shard_shapes"] == [[rows, 2], [rows, 2]]
    assert out["params_replicated"]
    assert out["reshard_spec"] == ["data"] and out["after_reshard_iteration"] == 3 * CHUNK


def _close(a, b, rtol, atol) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind in "biu" or a.dtype == bool:
        return np.array_equal(a, b)
    return np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True)


def test_sharded_training_matches_one_device(result, one_device):
    _, arrays = result
    ref_state, ref_metrics = one_device
    ref = ckpt_lib.flatten(ref_state)
    sharded = {k[len("state/"):]: v for k, v in arrays.items() if k.startswith("state/")}
    assert sorted(sharded) == sorted(ref)
    assert int(sharded["iteration"]) == int(ref["iteration"]) == 2 * CHUNK
    assert int(sharded["grad_steps"]) == int(ref["grad_steps"]) > 0
    # learner state: tight. The env: its observable state (float reassociation in the MJX
    # solver makes internals such as constraint forces differ more, and drift is chaotic).
    env_view = ("env.env.obs", "env.env.data.qpos", "env.env.data.qvel", "env.env.reward", "env.env.done",
                "env.env.info.step")
    mism = []
    for name, a in ref.items():
        if name.startswith(("params", "target_params", "opt_state")):
            tol = (1e-4, 1e-5)
        elif name.startswith("buffer") or name.startswith(env_view):
            tol = (1e-3, 1e-3)
        else:
            continue
        if not _close(a, sharded[name], *tol):
            mism.append(name)
    sharded_metrics = {k[len("metrics/"):]: v for k, v in arrays.items() if k.startswith("metrics/")}
    assert sorted(sharded_metrics) == sorted(ref_metrics)
    mism += [f"metrics.{k}" for k in ref_metrics if not _close(ref_metrics[k], sharded_metrics[k], 1e-4, 1e-5)]
    assert mism == [], mism
    loss = sharded_metrics["loss"]
    assert np.isfinite(loss).sum() > 0  # it learned
    np.testing.assert_allclose(np.nan_to_num(loss, nan=-1), np.nan_to_num(ref_metrics["loss"], nan=-1),
                               rtol=1e-4, atol=1e-5)
