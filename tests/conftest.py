"""Shared test set-up: JAX's persistent compilation cache, so MJX compiles once per machine."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402

CACHE = Path(__file__).resolve().parents[1] / ".cache" / "jax"
CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
