"""JAX's persistent compilation cache, set up in one place for every entry point.

An MJX step inside a jitted loop takes 10-40 s to compile; with the cache it compiles once per
machine. The cache lives in <repo>/.cache/jax, or in $JAX_COMPILATION_CACHE_DIR (which JAX
itself reads too).
"""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parents[1] / ".cache" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None, min_compile_s: float = 1.0) -> None:
    """Use the cache at `path`; without one, keep a cache already set up (by
    $JAX_COMPILATION_CACHE_DIR, tests/conftest.py or a caller), else use DEFAULT_DIR. Only
    programs that took at least `min_compile_s` to compile are written."""
    import jax

    if path is None:
        if jax.config.jax_compilation_cache_dir:
            return
        path = DEFAULT_DIR
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
