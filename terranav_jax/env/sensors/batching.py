"""Chunked batching for the heavy per-env sensor functions.

`map_in_chunks(fn, args, chunk)` runs fn over a batch of N envs in chunks of ``chunk`` envs
with `lax.map` (each chunk vmapped), so a chunk's working set stays in cache and memory stays
bounded; `staged_vmap` gives a per-env function a custom `jax.vmap` rule that does this, stage
by stage. Chunks bound a stage's working set. Under the project's XLA options
(`terranav_jax.xla_options`) on the 2-core CPU machine only the paper preset's point cloud still
gains from small ones (8 envs: 306 against 345 ms for 256 envs at 32); the cameras and the cpu
preset's points are fastest in one chunk of up to 256 / 64 envs (a 34-slot evaluation batch:
the 50 x 50 camera 10.8 -> 6.3 ms, the cpu preset's points 9.8 -> 5.8 ms against chunks of 16,
which padded 34 envs to 48), hence the defaults (docs/experiments.md, 2026-12-24 afternoon).

Chunking is a CPU cache trick: on any other backend (a GPU wants one wide vmap) the chunk is
the whole batch, whatever the config says (`chunk_size`). Chunked and unchunked give the same
numbers (tests).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def pad_batch(x, n_pad):
    if n_pad == 0:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (n_pad,) + x.shape[1:])], 0)


def chunk_size(chunk: int, n: int, backend: str | None = None) -> int:
    """Envs per chunk for a batch of n: at most ``chunk`` on CPU, in as few chunks as that allows
    and as even as they can be (34 envs at 16: 3 chunks of 12, not 16 + 16 + 2 padded to 16);
    the whole batch on other backends."""
    if (backend or jax.default_backend()) != "cpu":
        return n
    chunk = max(1, min(chunk, n))
    n_chunks = -(-n // chunk)
    return -(-n // n_chunks)


def map_in_chunks(fn, args, chunk: int, batched: bool = False):
    """fn vmapped over the leading axis of every leaf of ``args``, chunk envs at a time (on CPU;
    one vmap over the whole batch elsewhere, see `chunk_size`). ``batched``: fn already takes a
    batch (a chunk of envs at a time), e.g. to decide per chunk what work it can skip."""
    leaves = jax.tree.leaves(args)
    n = leaves[0].shape[0]
    chunk = chunk_size(chunk, n)
    over = fn if batched else jax.vmap(fn)
    if chunk == n:
        return over(*args)
    n_chunks = -(-n // chunk)
    n_pad = n_chunks * chunk - n
    xs = jax.tree.map(lambda x: pad_batch(x, n_pad).reshape((n_chunks, chunk) + x.shape[1:]), args)
    out = jax.lax.map(lambda c: over(*c), xs)
    return jax.tree.map(lambda y: y.reshape((n_chunks * chunk,) + y.shape[2:])[:n], out)


def one_env(batched_fn):
    """A per-env function from one that takes a batch: a batch of one."""
    def fn(*args):
        out = batched_fn(*jax.tree.map(lambda x: jnp.asarray(x)[None], args))
        return jax.tree.map(lambda y: y[0], out)
    return fn


def broadcast_unbatched(args, in_batched, axis_size):
    return jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), args, in_batched)


def staged_vmap(stages, order=None):
    """Compose per-env stages ``[(fn, chunk), ...]``: stage i's outputs (a tuple) are stage
    i+1's arguments. Unbatched calls run the stages in turn; under `jax.vmap` each stage runs
    over the whole batch, in chunks of ``chunk`` envs (lax.map) or, for chunk None, as one
    plain vmap (better for long loops over small per-env arrays, e.g. FPS). A stage
    ``(fn, chunk, True)`` takes a batch itself (a chunk at a time; one env is a batch of one).

    ``order``: a per-env function of the arguments giving an int32 rank. Under `jax.vmap`, when
    some stage runs in more than one chunk, the envs are sorted by rank (a stable sort) before
    the stages and put back in their order after them, so that envs of equal rank share chunks:
    a batched stage that skips work its chunk does not need (`outliers.mean_knn_structured`)
    then skips it for whole chunks instead of doing it for every chunk that holds one env in
    need. Per-env results do not depend on the chunk an env lands in, so the outputs are the
    unsorted ones (test)."""

    def run(*args):
        for fn, _, *batched in stages:
            args = one_env(fn)(*args) if batched and batched[0] else fn(*args)
        return args

    @custom_vmap
    def f(*args):
        return run(*args)

    @f.def_vmap
    def _rule(axis_size, in_batched, *args):
        args = tuple(broadcast_unbatched(list(args), in_batched, axis_size))
        sort = order is not None and any(chunk is not None and chunk_size(chunk, axis_size) < axis_size
                                         for chunk, *_ in (s[1:] for s in stages))
        if sort:
            perm = jnp.argsort(jax.vmap(order)(*args), stable=True)
            args = jax.tree.map(lambda x: x[perm], args)
        for fn, chunk, *batched in stages:
            batched = bool(batched and batched[0])
            if chunk is None:
                args = fn(*args) if batched else jax.vmap(fn)(*args)
            else:
                args = map_in_chunks(fn, args, chunk, batched)
        if sort:
            back = jnp.argsort(perm)
            args = jax.tree.map(lambda y: y[back], args)
        return args, jax.tree.map(lambda _: True, args)

    return f
