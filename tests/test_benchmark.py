"""The throughput benchmark at a tiny size: env stepping (physics, N=4, 2 steps), native
MuJoCo, the training-loop timing (the suite's tiny stage, tests/tiny.py, via --train-config)
and the JSON / markdown it writes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from tiny import CHUNK, tiny_data

from terranav_jax import benchmark as bench


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    js, md, cfg = d / "bench.json", d / "bench.md", d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_data(d)))  # the suite's tiny stage: its chunk is compiled once
    # N = 4 and rugged_obstacle without sensors: the same VecEnv programs as tests/test_env.py
    rc = bench.main(["--sizes", "4", "--modes", "physics", "--steps", "2", "--warm-chunks", "1", "--rounds", "2",
                     "--train", "--train-config", str(cfg),
                     "--train-chunks", "1", "--json", str(js), "--markdown", str(md)])
    assert rc == 0
    return json.loads(js.read_text()), md.read_text()


def positive(*xs):
    return all(isinstance(x, (int, float)) and np.isfinite(x) and x > 0 for x in xs)


def test_env_stepping_rows(ran):
    out, _ = ran
    for k in ("host", "device", "platform", "device_count", "cpu_count", "jax", "steps"):
        assert k in out, k
    (r,) = out["results"]
    assert (r["mode"], r["n"], r["devices"]) == ("physics", 4, 1)
    assert positive(r["env_steps_per_s"], r["compile_s"], r["reset_compile_s"], r["wall_s"], r["peak_rss_mib"])
    assert "state" not in r
    assert r["steps_before"] == 4  # the compile chunk and one warm-up chunk of 2 steps before the timed ones
    assert len(r["rates"]) == 2 and r["env_steps_per_s"] == pytest.approx(np.median(r["rates"]))
    (nat,) = out["native"]
    assert nat["n"] == 4 and positive(nat["env_steps_per_s"], nat["physics_steps_per_s"], nat["threads"])
    (alone,) = out["physics_alone"]  # MJX's physics alone, the native row's counterpart
    assert (alone["mode"], alone["n"], alone["devices"]) == ("physics alone", 4, 1)
    assert positive(alone["env_steps_per_s"], alone["compile_s"], alone["wall_s"])
    # two alternating rounds, each timed over at least 1 s; the ratio is the median of theirs
    assert len(alone["ratios"]) == len(alone["rates"]) == len(nat["rates"]) == 2
    assert alone["wall_s"] >= 2.0 and nat["wall_s"] >= 2.0
    np.testing.assert_allclose(alone["ratios"], np.array(alone["rates"]) / np.array(nat["rates"]))
    assert alone["ratio"] == pytest.approx(np.median(alone["ratios"]))


def test_training_rows(ran):
    out, _ = ran
    (t,) = out["training"]
    assert (t["stage"], t["n"], t["devices"], t["iterations"], t["modalities"]) == ("a", 4, 1, CHUNK, ["pose"])
    assert t["grad_steps"] == CHUNK  # learning runs in every iteration of the timed chunk
    assert positive(t["iterations_per_s"], t["env_steps_per_s"], t["compile_s"], t["init_s"], t["peak_rss_mib"])
    np.testing.assert_allclose(t["env_steps_per_s"], t["n"] * t["iterations_per_s"])


def test_markdown_tables(ran):
    out, md = ran
    assert md == bench.markdown(out)
    lines = md.splitlines()
    assert lines[0].startswith("# terranav_jax benchmark:")
    rows = [ln for ln in lines if ln.startswith("| physics | 4 | 1 |")]
    assert len(rows) == 1 and rows[0].count("|") == 9
    assert any(ln.startswith("| native MuJoCo (") for ln in lines)
    alone = [ln for ln in lines if ln.startswith("| physics alone (MJX step, no d_obs) | 4 | 1 |")]
    assert len(alone) == 1 and alone[0].count("|") == 9 and not alone[0].endswith("| - |")  # with its ratio
    assert any(ln.startswith("| a (flat_open) | pose | 4 | 1 | 16 |") for ln in lines)
    header = [ln for ln in lines if ln.startswith("| stage |")]
    assert len(header) == 1 and "iterations/s" in header[0] and "compile (s)" in header[0]


def test_bad_arguments_are_refused():
    for argv in (["--modes", "sonar"], ["--sizes", "two"], ["--devices", "0"], ["--devices", "64"],
                 ["--train-stages", "legs"], ["--train-config", "no/such/config.yaml"],
                 ["--warm-chunks", "-1"], ["--rounds", "0"]):
        with pytest.raises(SystemExit) as e:
            bench.main(argv)
        assert e.value.code == 2, argv


def test_peak_memory_helpers():
    assert bench.peak_rss_mib() > 0
    if bench.reset_peak_rss():  # Linux: the high-water mark restarts from the current RSS
        assert bench.peak_rss_mib() > 0
    dev = bench.device_peak_mib()
    assert dev is None or dev >= 0


def test_the_env_rows_sense_as_training_does():
    """`--preset cpu` times the env that the curriculum's stage 4 trains in (50 x 50 depth, 64
    points, d_obs from the depth image), `--preset paper` Table I's sensors."""
    from terranav_jax.train.config import load_config
    from terranav_jax.train.dqn import stage_env_config

    stage4 = load_config(Path(__file__).resolve().parents[1] / "configs" / "stage4_full.yaml", check_sources=False).stages[0]
    assert bench.sensor_config("full", "cpu") == stage_env_config(stage4).sensors
    cpu, paper = bench.sensor_config("full", "cpu"), bench.sensor_config("full", "paper")
    assert (cpu.depth.height, cpu.depth.width, cpu.points.n_points) == (50, 50, 64)
    assert (paper.depth.height, paper.depth.width, paper.points.n_points) == (100, 100, 1024)
    assert bench.sensor_config("depth", "cpu").points is None and bench.sensor_config("points", "cpu").depth is None
    assert bench.sensor_config("physics", "cpu") is None


def test_the_benchmark_scripts_load():
    """Every script in benchmarks/ loads (its imports resolve) and has a main: they are run by
    hand, so nothing else would notice one that no longer starts."""
    for path in sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("*.py")):
        spec = importlib.util.spec_from_file_location(f"benchmark_script_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        assert callable(getattr(module, "main", None)), path.name
