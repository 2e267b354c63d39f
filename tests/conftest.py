"""Shared test set-up: JAX's persistent compilation cache, so MJX compiles once per machine, and
XLA's backend optimisation off: the suite's time is compiles (an MJX step inside a loop takes
10-40 s to compile, and runs for milliseconds), and LLVM's optimisation passes are ~30 % of each.
Every process of the suite (subprocess tests inherit the environment) compiles the same way, so
bit-for-bit comparisons between them hold. `TERRANAV_TEST_XLA_OPT=1` keeps XLA's default."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("TERRANAV_TEST_XLA_OPT") != "1":
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

CACHE = Path(os.environ.get("TERRANAV_TEST_CACHE", Path(__file__).resolve().parents[1] / ".cache" / "jax"))
CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="session")
def tiny_trainer(tmp_path_factory):
    """(RunConfig, Trainer) of tests/tiny.py: one compiled training chunk for the whole session."""
    from tiny import tiny_config

    from terranav_jax.train.config import net_config
    from terranav_jax.train.dqn import make_train

    cfg = tiny_config(tmp_path_factory.mktemp("tiny_runs"))
    stage = cfg.stages[0]
    return cfg, make_train(stage, net_config(cfg, stage))
