"""Faults and bad input: a diverged loss, corrupt or truncated files, a changed config, bad names
and values, a kill at any moment, a full disk. Each gets a one-line error naming what is wrong
(exit 2 for bad input, 1 for a run that cannot go on) and nothing already saved is lost.

The subprocess tests run `python -m terranav_jax.train` on the suite's tiny config (its chunk is
read from the persistent compilation cache), so resume is checked across fresh processes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml
from tiny import CHUNK, tiny_config, tiny_data

from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train import files
from terranav_jax.train.config import ConfigError, build_config
from terranav_jax.train.validate import validate
from terranav_jax.train.run import StopFlag, TrainingDiverged, run_stage
from terranav_jax.train.rundir import read_run_config

REPO = Path(__file__).resolve().parents[1]


def leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def restored(trainer, stage_dir):
    like = jax.device_get(trainer.init_state(jax.random.PRNGKey(0)))
    return ckpt_lib.StageCheckpointer(stage_dir).restore(like)[0]


# ---------------------------------------------------------------- a second Ctrl-C
# The command with its training replaced by a stage that sleeps in a thread for five minutes, as a
# training thread does in the middle of a chunk; "ready" once it sleeps.
SLEEPING_STAGE = """
import runpy, sys, time
import terranav_jax.train.run as r

def stage(name, line):
    print("ready", flush=True)
    time.sleep(300)
    return {}

def run(cfg, resume, progress):
    with r.StopFlag() as stop:
        r._schedule(["a"], {"a": []}, set(), 1, stage, stop, lambda name, result: None)

r.run = run
sys.argv = sys.argv[1:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


@pytest.mark.parametrize("command", ["train", "reproduce"])
def test_a_second_ctrl_c_exits_at_once_without_waiting_for_the_training_threads(command, tmp_path):
    if command == "train":
        argv = ["terranav_jax.train", "--no-progress", f"out_dir={tmp_path}"]
        said = "aborted without saving"
    else:
        plan = yaml.safe_load((REPO / "configs/reproduce.yaml").read_text())
        plan.update(out=str(tmp_path / "runs"), report=str(tmp_path / "report"), archive=str(tmp_path / "kept"))
        (tmp_path / "plan.yaml").write_text(yaml.safe_dump(plan))
        argv = ["terranav_jax.report.reproduce", "--plan", str(tmp_path / "plan.yaml"), "--rows", "curriculum",
                "--seeds", "0"]
        said = "aborted"
    proc = subprocess.Popen([sys.executable, "-c", SLEEPING_STAGE, *argv], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        lines = iter(proc.stdout.readline, "")  # up to "ready" (imports may print before it)
        assert any(line.strip() == "ready" for line in lines), "the command ended before its stage started"
        proc.send_signal(signal.SIGINT)  # first: stop after the chunk
        time.sleep(1)  # two signals close together would reach Python's handler as one
        proc.send_signal(signal.SIGINT)  # second: abort now
        proc.wait(timeout=60)  # the sleeping stage would hold the process for 300 s
    finally:
        proc.kill()
    err = proc.stderr.read()
    assert proc.returncode == 130, err
    assert said in err and "Traceback" not in err, err


# ---------------------------------------------------------------- a diverged loss
def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tiny_trainer, tmp_path):
    _, trainer = tiny_trainer
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK)
    calls = [0]

    def chunk(state):  # the second chunk diverges
        state, m = trainer.chunk(state)
        calls[0] += 1
        if calls[0] == 2:
            m = dict(m, loss=m["loss"].at[2].set(np.nan))
        return state, m

    with pytest.raises(TrainingDiverged, match=rf"a: the loss is not finite at iteration {CHUNK + 3}; the last good "
                                               rf"checkpoint is iteration {CHUNK}.*lr="):
        run_stage(tmp_path / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer._replace(chunk=chunk))
    assert ckpt_lib.complete_steps(tmp_path / "run" / "a" / "checkpoints") == [CHUNK]
    assert not (tmp_path / "run" / "a" / "done.json").exists()


def test_resume_takes_a_smaller_lr_but_refuses_a_changed_shape(tiny_trainer, tmp_path):
    _, trainer = tiny_trainer
    run_dir = tmp_path / "run"
    cfg = tiny_config(tmp_path, iterations=2 * CHUNK)
    (run_dir).mkdir()
    files.write_text(run_dir / "config.yaml", yaml.safe_dump(tiny_data(tmp_path, iterations=2 * CHUNK)))
    stop = StopFlag()
    stop.requested = True  # stop after the first chunk, as after a Ctrl-C
    run_stage(run_dir, cfg, 0, stop, progress=False, trainer=trainer)
    before = (run_dir / "config.yaml").read_text()
    with pytest.raises(ConfigError, match=r"num_envs: 4 in the checkpoint, 8 now.*Only iterations, lr"):
        read_run_config(run_dir, ["num_envs=8", "resets_per_step=2", "buffer_size=512"])
    assert (run_dir / "config.yaml").read_text() == before  # a refused change is not written
    cfg_lr = read_run_config(run_dir, ["stages.a.lr=3e-4", "iterations=18"])
    assert cfg_lr.stages[0].learner.lr == 3e-4 and "lr: 0.0003" in (run_dir / "config.yaml").read_text()
    result = run_stage(run_dir, cfg_lr, 0, StopFlag(), progress=False, trainer=trainer)
    assert result["iterations"] == 18


# ---------------------------------------------------------------- checkpoints
def test_corrupt_latest_checkpoint_falls_back_to_the_previous(tiny_trainer, tmp_path, capsys):
    _, trainer = tiny_trainer
    cfg = tiny_config(tmp_path, iterations=2 * CHUNK)
    run_stage(tmp_path / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    ckpts = tmp_path / "run" / "a" / "checkpoints"
    assert ckpt_lib.complete_steps(ckpts) == [CHUNK, 2 * CHUNK]
    good = ckpt_lib.load_params(tmp_path / "run" / "a", CHUNK)
    for f in (ckpts / str(2 * CHUNK) / "state").rglob("*"):  # truncate the newest state's data
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"")
    for f in (ckpts / str(2 * CHUNK) / "params").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"")
    state = restored(trainer, tmp_path / "run" / "a")
    assert int(state.iteration) == CHUNK
    assert leaves_equal(ckpt_lib.load_params(tmp_path / "run" / "a"), good)
    assert f"{ckpts}/{2 * CHUNK} is unreadable" in capsys.readouterr().err
    # a numeric folder that orbax never finished is not a checkpoint; none readable is one line
    (ckpts / "99").mkdir()
    assert ckpt_lib.complete_steps(ckpts) == [CHUNK, 2 * CHUNK]
    for f in (ckpts / str(CHUNK)).rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"")
    with pytest.raises(ckpt_lib.CheckpointError, match=r"no readable checkpoint"):
        ckpt_lib.load_params(tmp_path / "run" / "a")


# ---------------------------------------------------------------- files and values
def test_truncated_run_files_are_named(tmp_path):
    (tmp_path / "done.json").write_text('{"stage": "a", "wall')
    with pytest.raises(files.RunFileError, match=r"done.json: not valid JSON"):
        files.read_json(tmp_path / "done.json")
    (tmp_path / "config.yaml").write_text("name: x\nstages: [\n  - {name: a\n")
    with pytest.raises(ConfigError, match=r"config.yaml: not valid YAML: .* at line \d+, column \d+"):
        read_run_config(tmp_path)
    files.write_json(tmp_path / "out.json", {"x": float("nan")})
    assert files.read_json(tmp_path / "out.json") == {"x": None}
    assert not list(tmp_path.glob(".*.tmp"))


def test_checkpoints_from_several_threads_at_once_all_complete(tmp_path):
    """Restarts and stages side by side save, restore and keep their best parameters from
    threads of one process. Unserialised, orbax's saves wait on each other's signals until a
    300 s TimeoutError (seen in this suite); every orbax call in train/checkpoint.py holds one
    lock, so all of them complete, each with its own contents."""
    import threading
    from typing import NamedTuple

    class State(NamedTuple):
        params: dict
        counter: np.ndarray

    errors = []

    def work(t):
        try:
            for i in range(15):
                ckpt = ckpt_lib.StageCheckpointer(tmp_path / f"stage{t}")
                state = State({"w": np.full((64,), 100 * t + i, np.float32)}, np.arange(10) + i)
                ckpt.save(i, state, {"i": i})
                ckpt_lib.save_tree(tmp_path / f"best{t}-{i}", state.params)
                assert ckpt_lib.restore_tree(tmp_path / f"best{t}-{i}", state.params)["w"][0] == 100 * t + i
                assert ckpt_lib.load_params(tmp_path / f"stage{t}")["w"][0] == 100 * t + i
                back, meta = ckpt.restore(state)
                assert meta["i"] == i and np.array_equal(back.counter, state.counter)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(f"thread {t}: {e!r}")

    threads = [threading.Thread(target=work, args=(t,), daemon=True) for t in range(4)]
    for thread in threads:
        thread.start()
    deadline = time.time() + 120  # for all four together
    for thread in threads:
        thread.join(timeout=max(0.0, deadline - time.time()))
    assert not any(thread.is_alive() for thread in threads), "checkpoint saves hung"
    assert errors == []


def test_a_run_folder_trains_in_one_process_at_a_time(tmp_path):
    """A second trainer on a folder that another process trains is refused by name, before it
    builds anything; a holder that dies (even by SIGKILL) leaves no stale lock."""
    from terranav_jax.train.run import run
    from terranav_jax.train.rundir import create_run_dir, training_lock

    cfg = tiny_config(tmp_path / "runs")
    run_dir = create_run_dir(cfg, tmp_path / "runs" / "held")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from terranav_jax.train.rundir import training_lock\n"
                               "with training_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(600)",
         str(run_dir)], stdout=subprocess.PIPE, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    try:
        lines = iter(holder.stdout.readline, "")  # mujoco may print import notices first
        assert any(line.strip() == "held" for line in lines)
        with pytest.raises(files.RunFileError, match=rf"held: another process \(pid {holder.pid}\) is training"):
            run(cfg, run_dir, progress=False)
        assert not (run_dir / "a").exists()  # refused before the stage started
    finally:
        holder.kill()
        holder.wait()
    with training_lock(run_dir):  # the killed holder's lock went with it
        with pytest.raises(files.RunFileError, match="another process"):  # and this one is exclusive too
            with training_lock(run_dir):
                pass
    with training_lock(run_dir):  # released on leaving the block
        pass


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    files.write_json(target, {"old": 1})

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(files.RunFileError, match=r"summary.json: cannot write \(No space left on device\)"):
        files.write_json(target, {"new": 2})
    assert files.read_json(target) == {"old": 1} and not list(tmp_path.glob(".*.tmp"))


def test_bad_names_values_and_widths_are_refused(tmp_path):
    for name in ("..", ".", "a/b", "a b", ""):
        with pytest.raises(ConfigError, match=r"name: must be letters"):
            cfg = build_config(tiny_data(tmp_path, stages=[{"name": name}]))
            validate(cfg)
    with pytest.raises(ConfigError, match=r"lstm_hidden: must be an integer >= 1, got 0"):
        validate(build_config({**tiny_data(tmp_path), "net": {"lstm_hidden": 0}}))
    with pytest.raises(ConfigError, match=r"pose_hidden: every size must be an integer >= 1"):
        validate(build_config({**tiny_data(tmp_path), "net": {"pose_hidden": [8, -1]}}))
    with pytest.raises(ConfigError, match=r"boulders.height\[1\]: 1e\+30 is too large"):
        validate(build_config(tiny_data(tmp_path, scenario_overrides={"boulders.height": [0.5, 1e30]})))


def test_malformed_scenario_yaml_and_evaluate_options_are_one_line(tmp_path, capsys):
    from terranav_jax import evaluate as ev
    from terranav_jax.env import ScenarioError, load_scenario

    bad = tmp_path / "bad.yaml"
    bad.write_text("roughness: {amplitude: 0.1\nmax_steps: 10\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: not valid YAML: .* at line"):
        load_scenario(bad)
    assert ev.main(["--policy", "straight", "--scenario", "flat_open", "--set", "max_steps=[1,"]) == 2
    assert "--set 'max_steps=[1,': the value is not valid YAML" in capsys.readouterr().err
    assert ev.main(["--policy", "straight", "--scenario", "flat_open", "--json", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "x.npz" in err and "sidecar" in err or "the trajectories go to the .npz" in err


# ---------------------------------------------------------------- fresh processes, kills, a full disk
# A full disk for the CLI's process: writes past the limit fail with EFBIG (SIGXFSZ ignored). Set in a
# launcher that then execs the CLI, not in a preexec_fn: that would fork the multithreaded JAX process.
_LIMITED = ("import os, resource, signal, sys; n = int(sys.argv[1]); signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (n, n)); os.execv(sys.executable, [sys.executable, *sys.argv[2:]])")


def _cli(run_args, cwd, timeout=300, limit_bytes=None):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir)
    launch = [sys.executable] if limit_bytes is None else [sys.executable, "-c", _LIMITED, str(int(limit_bytes))]
    return subprocess.Popen([*launch, "-m", "terranav_jax.train", "--no-progress", *run_args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _config_file(tmp_path, **changes) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(tiny_data(tmp_path / "runs", **changes)))
    return path


def _run_dir(tmp_path) -> Path:
    (d,) = [p for p in (tmp_path / "runs").iterdir() if not p.is_symlink()]
    return d


@pytest.fixture(scope="module")
def uninterrupted(tiny_trainer, tmp_path_factory):
    """The tiny stage run to 4 chunks in this process: the reference of the subprocess runs."""
    _, trainer = tiny_trainer
    d = tmp_path_factory.mktemp("whole")
    cfg = tiny_config(d, iterations=4 * CHUNK)
    run_stage(d / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    return restored(trainer, d / "run" / "a")


def test_killed_at_random_moments_resumes_to_the_uninterrupted_run(tiny_trainer, uninterrupted, tmp_path):
    """SIGKILL at random moments (compiling, stepping, saving a checkpoint), then --resume in a new
    process each time, until the run is done: the final state equals the uninterrupted run's."""
    _, trainer = tiny_trainer
    cfg = _config_file(tmp_path, iterations=4 * CHUNK)
    rng = np.random.default_rng(0)
    proc = _cli(["--config", str(cfg)], tmp_path)
    kills = 0
    for attempt in range(4):  # at most 3 kills, then it runs to the end
        try:
            proc.wait(timeout=float(rng.uniform(3.0, 9.0)) if attempt < 3 else 300)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
        if proc.returncode == 0:
            break
        runs = tmp_path / "runs"
        made = [p for p in runs.iterdir() if not p.is_symlink()] if runs.is_dir() else []
        if not made or not (made[0] / "config.yaml").exists():  # killed before the run folder was written
            import shutil

            shutil.rmtree(runs, ignore_errors=True)
            proc = _cli(["--config", str(cfg)], tmp_path)
        else:
            proc = _cli(["--resume", str(made[0])], tmp_path)
    proc.wait(timeout=300)
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    assert kills >= 1
    state = restored(trainer, _run_dir(tmp_path) / "a")
    assert int(state.iteration) == 4 * CHUNK
    assert leaves_equal(state, uninterrupted), "the killed and resumed run differs from the uninterrupted one"


def test_a_full_disk_stops_cleanly_and_the_run_resumes(tiny_trainer, uninterrupted, tmp_path):
    _, trainer = tiny_trainer
    cfg = _config_file(tmp_path, iterations=4 * CHUNK)
    proc = _cli(["--config", str(cfg)], tmp_path, limit_bytes=60_000)  # room for logs, not for a checkpoint
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err[-2000:]
    # orbax logs its own traceback from another thread, around our line and into it (indentation,
    # or the end of its last line before ours, e.g. "RuntimeError: [train] stopped: ..."): our
    # report is the one line that holds "[train] stopped:", from there on
    ours = [ln[ln.index("[train] stopped:"):] for ln in err.splitlines() if "[train] stopped:" in ln]
    assert len(ours) == 1 and "cannot write" in ours[0] and "--resume" in ours[0], err[-2000:]
    proc = _cli(["--resume", str(_run_dir(tmp_path))], tmp_path)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    state = restored(trainer, _run_dir(tmp_path) / "a")
    assert leaves_equal(state, uninterrupted)
