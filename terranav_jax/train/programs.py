"""The compiled programs a long process keeps, and letting them go when memory maps run short.

Every compiled XLA CPU program maps a few regions of memory. A process that trains and evaluates
many runs (`report.reproduce`: a plan's rows over seeds) keeps trainers (`learners.py`) and
evaluators (`evaluate.py`) for reuse, and each scene evaluated adds one; past Linux's
`vm.max_map_count` (65,530 by default) LLVM cannot map the next program ("LLVM compilation
error: Cannot allocate memory") and the process dies. `release_if_crowded` drops every kept
program once the process holds more than a fraction of that limit: later runs compile again
(from the persistent compilation cache) and compute the same results.
"""

from __future__ import annotations

import gc
from pathlib import Path

CROWDED = 0.5  # release once the process holds half of vm.max_map_count


def memory_maps() -> int | None:
    """How many memory regions this process maps (None where /proc does not say)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def map_limit() -> int | None:
    """The most regions a process may map (vm.max_map_count; None where unknown)."""
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def release() -> None:
    """Drops every kept trainer and evaluator and JAX's compiled-function caches."""
    import jax

    from terranav_jax.train import evaluate, learners

    learners.forget_trainers()
    evaluate.forget_evaluators()
    jax.clear_caches()
    gc.collect()


def release_if_crowded(fraction: float = CROWDED) -> bool:
    """Releases the kept programs when this process maps more than `fraction` of the limit;
    returns whether it did."""
    used, limit = memory_maps(), map_limit()
    if used is None or limit is None or used <= fraction * limit:
        return False
    release()
    return True
