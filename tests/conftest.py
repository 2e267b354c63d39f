"""Shared test set-up: JAX's persistent compilation cache, so MJX compiles once per machine, and
XLA:CPU set to compile fast: an MJX step inside a loop takes 10-40 s to compile and runs for
milliseconds (compiles are a third of the suite's time on an empty cache; most of the rest is
tracing and lowering, which the cache does not save: docs/experiments.md). LLVM's optimisation passes off saved ~30 % of each compile,
and XLA's elemental emitters instead of its newer fusion emitters ~30 % more (the tiny training
chunk: 39 s -> 28 s). Every process of the suite (subprocess tests inherit the environment)
compiles the same way, so bit-for-bit comparisons between them hold. `TERRANAV_TEST_XLA_OPT=1`
keeps XLA's defaults."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("TERRANAV_TEST_XLA_OPT") != "1":
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0",
                                        "--xla_cpu_use_fusion_emitters=false"]).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

CACHE = Path(os.environ.get("TERRANAV_TEST_CACHE", Path(__file__).resolve().parents[1] / ".cache" / "jax"))
CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# The suite runs on 2 pytest-xdist workers, one test file each at a time (pyproject.toml: a
# compile uses one core, so two at once halve the wall time). The files that take longest
# (their compiles) go first, so that no worker starts a long file near the end; the files that
# train the tiny stage (tests/tiny.py) after test_train.py, whose first test compiles its chunk,
# so that the other worker reads that chunk from the compilation cache instead of compiling it
# at the same time (test_env.py and test_sensors.py, which do not train, go first there).
LONGEST_FIRST = ("test_train.py", "test_env.py", "test_sensors.py", "test_faults.py", "test_reproduce.py", "test_pqn.py",
                 "test_benchmark.py", "test_sharding.py", "test_nets.py", "test_evaluate.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within a file kept


@pytest.fixture(scope="session")
def tiny_trainer(tmp_path_factory):
    """(RunConfig, Trainer) of tests/tiny.py: one compiled training chunk for the whole session."""
    from tiny import tiny_config

    from terranav_jax.train.dqn import make_train
    from terranav_jax.train.resolve import net_config

    cfg = tiny_config(tmp_path_factory.mktemp("tiny_runs"))
    stage = cfg.stages[0]
    return cfg, make_train(stage, net_config(cfg, stage))
