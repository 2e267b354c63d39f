"""Atomic orbax checkpoints of a training stage (no pickle).

A stage directory holds `checkpoints/<iteration>/` managed by `orbax.checkpoint.
CheckpointManager` (orbax writes into a temporary directory and renames it when complete,
so a checkpoint is either whole or absent). Each checkpoint has three items:

  params  the online network's parameters, every module, as a nested dict (what later
          stages load);
  state   every leaf of the TrainState (trainable and frozen params, target params,
          optimiser state, replay buffer, env state, RNG key, counters), as a flat dict keyed by the
          leaf's path, restored into the structure of a freshly initialised state;
  meta    JSON: counters, wall time, stage name, config digest.
"""

from __future__ import annotations

import functools
import threading
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

# Orbax is not safe for saves from several threads at once: its save steps synchronise through
# process-wide signal keys, and two concurrent saves (restarts or stages side by side) can wait
# on each other's keys until a 300 s TimeoutError. Every orbax call here holds this lock.
_ORBAX = threading.RLock()


def _one_at_a_time(fn):
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with _ORBAX:
            return fn(*args, **kwargs)

    return wrapped


def _key_name(path) -> str:
    parts = []
    for k in path:
        if isinstance(k, jax.tree_util.DictKey):
            parts.append(str(k.key))
        elif isinstance(k, jax.tree_util.GetAttrKey):
            parts.append(k.name)
        elif isinstance(k, jax.tree_util.SequenceKey):
            parts.append(str(k.idx))
        elif isinstance(k, jax.tree_util.FlattenedIndexKey):
            parts.append(str(k.key))
        else:  # pragma: no cover
            parts.append(str(k))
    return ".".join(parts)


def flatten(tree) -> dict:
    """{leaf path: leaf}, without zero-size leaves (orbax cannot store them; unflatten
    recreates them from the reference structure)."""
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    out = {}
    for path, leaf in leaves:
        if int(np.prod(np.shape(leaf))) == 0:
            continue
        name = _key_name(path)
        if name in out:  # pragma: no cover
            raise ValueError(f"duplicate leaf name {name!r} in the checkpointed state")
        out[name] = leaf
    return out


def unflatten(like, flat: dict):
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = []
    for path, ref in paths:
        name = _key_name(path)
        if int(np.prod(ref.shape)) == 0:
            leaves.append(np.zeros(ref.shape, ref.dtype))
            continue
        if name not in flat:
            raise KeyError(f"checkpoint has no leaf {name!r}")
        leaf = np.asarray(flat[name])
        if leaf.shape != tuple(ref.shape) or leaf.dtype != ref.dtype:
            raise ValueError(f"checkpoint leaf {name!r}: {leaf.shape} {leaf.dtype} != expected {ref.shape} {ref.dtype}")
        leaves.append(leaf)
    return jax.tree_util.tree_unflatten(treedef, leaves)


class CheckpointError(RuntimeError):
    """No readable checkpoint where one was expected, or one cannot be written; names the folder."""


ITEMS = ("params", "state", "meta")


def complete_steps(directory) -> list[int]:
    """The steps under a `checkpoints/` folder that orbax finished writing (a numeric folder
    with orbax's `_CHECKPOINT_METADATA` and all three items), oldest first. Orbax writes into a
    temporary folder and renames it when done, so a kill mid-save leaves no such folder."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    steps = []
    for p in directory.iterdir():
        if p.is_dir() and p.name.isdigit() and (p / "_CHECKPOINT_METADATA").is_file() \
                and all((p / item).is_dir() for item in ITEMS):
            steps.append(int(p.name))
    return sorted(steps)


def _warn(msg: str) -> None:
    import sys

    print(f"[checkpoint] {msg}", file=sys.stderr, flush=True)


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0] if text else ''}"


class StageCheckpointer:
    @_one_at_a_time
    def __init__(self, stage_dir, max_to_keep: int = 2):
        self.directory = Path(stage_dir).resolve() / "checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                               enable_async_checkpointing=False)
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=ITEMS)

    def latest_step(self):
        steps = complete_steps(self.directory)
        return steps[-1] if steps else None

    def save(self, step: int, state, meta: dict) -> None:
        host = jax.device_get(state)
        params = host.full_params() if hasattr(host, "full_params") else host.params
        args = ocp.args.Composite(
            params=ocp.args.StandardSave(params),
            state=ocp.args.StandardSave(flatten(host)),
            meta=ocp.args.JsonSave(meta),
        )
        try:
            with _ORBAX:
                if int(step) in self.manager.all_steps():  # select_best rewrites a stage's last step
                    self.manager.delete(int(step))
                self.manager.save(int(step), args=args, force=True)
                self.manager.wait_until_finished()
        except Exception as e:  # noqa: BLE001 - orbax / tensorstore report a full disk in several types
            raise CheckpointError(f"{self.directory}: cannot write the checkpoint of step {step} ({_first_line(e)}); "
                                  f"the earlier ones are intact: free the space and --resume") from None

    @_one_at_a_time
    def restore(self, like, step: int | None = None, check_meta=None):
        """(state, meta) of `step` (default: the newest readable one), into the structure of
        `like`. A checkpoint that cannot be read is reported and the previous retained one is
        tried; `check_meta(meta, step)` may refuse a checkpoint (its exception propagates)."""
        steps = [step] if step is not None else complete_steps(self.directory)[::-1]
        if not steps:
            raise CheckpointError(f"{self.directory}: no complete checkpoint")
        abstract = {k: jax.ShapeDtypeStruct(v.shape, v.dtype) for k, v in flatten(like).items()}
        errors = []
        for s in steps:
            try:
                meta = self.manager.restore(s, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
            except Exception as e:  # noqa: BLE001 - any orbax / IO failure: try the previous step
                errors.append(f"step {s}: {_first_line(e)}")
                _warn(f"{self.directory}/{s} is unreadable ({_first_line(e)}); trying an earlier step")
                continue
            if check_meta is not None:
                check_meta(meta, s)
            try:
                out = self.manager.restore(s, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
                return unflatten(like, out["state"]), meta
            except Exception as e:  # noqa: BLE001
                errors.append(f"step {s}: {_first_line(e)}")
                _warn(f"{self.directory}/{s} is unreadable ({_first_line(e)}); trying an earlier step")
        raise CheckpointError(f"{self.directory}: no readable checkpoint ({'; '.join(errors)})")

    @_one_at_a_time
    def close(self):
        self.manager.close()


@_one_at_a_time
def save_params_only(stage_dir, step: int, params, meta: dict) -> None:
    """A checkpoint of `params` alone (an exported model: `load_params` reads it, a stage's
    `load:` and `evaluate --checkpoint` take it; its `state` item is a marker, so it cannot
    resume training)."""
    with ocp.CheckpointManager(Path(stage_dir).resolve() / "checkpoints",
                               options=ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False),
                               item_names=ITEMS) as mngr:
        mngr.save(int(step), args=ocp.args.Composite(
            params=ocp.args.StandardSave(jax.tree.map(np.asarray, params)),
            state=ocp.args.StandardSave({"exported": np.ones((), np.int32)}),
            meta=ocp.args.JsonSave({**meta, "exported": True})), force=True)
        mngr.wait_until_finished()


@_one_at_a_time
def save_tree(path, tree) -> None:
    """One pytree of arrays as a plain orbax checkpoint at `path` (which must not exist yet)."""
    with ocp.StandardCheckpointer() as saver:
        saver.save(Path(path).resolve(), jax.device_get(tree))


@_one_at_a_time
def restore_tree(path, like):
    """The pytree `save_tree` wrote at `path`, in the structure, shapes and dtypes of `like`."""
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), like)
    with ocp.StandardCheckpointer() as loader:
        return loader.restore(Path(path).resolve(), abstract)


@_one_at_a_time
def read_meta(stage_dir, step: int) -> dict:
    """The JSON meta item of one checkpoint (a small read: no arrays)."""
    directory = Path(stage_dir).resolve() / "checkpoints"
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False),
                               item_names=ITEMS) as mngr:
        return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


@_one_at_a_time
def load_params(stage_dir, step: int | None = None) -> dict:
    """The online parameters saved in a stage directory: its newest readable checkpoint by
    default (an unreadable one is reported and the previous retained one used)."""
    directory = Path(stage_dir).resolve() / "checkpoints"
    steps = [step] if step is not None else complete_steps(directory)[::-1]
    if not steps:
        raise CheckpointError(f"{directory}: no complete checkpoint")
    errors = []
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False),
                               item_names=ITEMS) as mngr:
        for s in steps:
            try:
                out = mngr.restore(s, args=ocp.args.Composite(params=ocp.args.StandardRestore()))
                return jax.tree.map(np.asarray, out["params"])
            except Exception as e:  # noqa: BLE001
                errors.append(f"step {s}: {_first_line(e)}")
                _warn(f"{directory}/{s} is unreadable ({_first_line(e)}); trying an earlier step")
    raise CheckpointError(f"{directory}: no readable checkpoint ({'; '.join(errors)})")


def stage_dir_has_checkpoint(path: Path) -> bool:
    """Whether a stage folder holds at least one complete checkpoint (checkpoint.complete_steps)."""
    return bool(complete_steps(Path(path) / "checkpoints"))
