"""The XLA options the project's programs compile with: `jit(fun, **jit_kwargs)`.

On CPU, XLA hands dot products to YNNPACK fusions by default. An MJX step is thousands of tiny
batched dots (10 x 10 mass matrices, 64-row contact Jacobians, Newton's line search), and on
those XLA's own emitter is faster. Measured on the 2-core CPU machine, each pair compiled and
timed in one process, interleaved (docs/experiments.md, 2026-12-24 morning): a 32-env MJX
physics step 3.9 -> 3.0 ms, the stage-4 env step (50 x 50 depth + 64 points) 40.4 -> 34.3 ms,
the training chunks of stages 2 / 3 / 4 1.28x / 1.16x / 1.07-1.22x the env-steps/s alone
(stage 4's two side by side, as the restarts run, 1.12-1.13x; stage 1's big dense batches
unchanged; `benchmarks/xla_options_ab.py`). On other backends nothing is set.

The heavy top-level programs compile through `jit` below: the training chunks (train/dqn.py,
train/pqn.py), the rollout of every evaluation (rollout.py) and the benchmark's env loop. JAX
takes compiler options only on a top-level jit, so the env's own jitted reset and step
(called inside those programs) keep plain `jax.jit`; called alone, one env at a time, they
compile with XLA's defaults. A user's own programs are untouched.
"""

from __future__ import annotations

import functools

import jax

# XLA DebugOptions field -> value; "" = the empty list of YNN fusion types (none)
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


def compiler_options() -> dict:
    """The options for programs on the default backend (CPU_OPTIONS on CPU, else none)."""
    return dict(CPU_OPTIONS) if jax.default_backend() == "cpu" else {}


class _Jit:
    """`jax.jit(fun, compiler_options=compiler_options(), ...)`, built at the first use, so that
    decorating at import time does not start a backend (a user may still choose one)."""

    def __init__(self, fun, kwargs):
        self._fun, self._kwargs, self._jitted = fun, kwargs, None
        functools.update_wrapper(self, fun)

    def _get(self):
        if self._jitted is None:  # two threads may both build it: equal programs, one kept
            kwargs = dict(self._kwargs)
            options = {**compiler_options(), **kwargs.pop("compiler_options", {})}
            self._jitted = jax.jit(self._fun, compiler_options=options, **kwargs)
        return self._jitted

    def __call__(self, *args, **kwargs):
        return self._get()(*args, **kwargs)

    def __getattr__(self, name):  # lower, trace, eval_shape, ...
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self._get(), name)


def jit(fun=None, **kwargs):
    """`jax.jit` with `compiler_options()`; also a decorator, with or without arguments
    (`@jit`, `@functools.partial(jit, static_argnums=0)`)."""
    if fun is None:
        return lambda f: jit(f, **kwargs)
    return _Jit(fun, dict(kwargs))
