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

from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp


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


class StageCheckpointer:
    def __init__(self, stage_dir, max_to_keep: int = 2):
        self.directory = Path(stage_dir).resolve() / "checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                               enable_async_checkpointing=False)
        self.manager = ocp.CheckpointManager(self.directory, options=options,
                                             item_names=("params", "state", "meta"))

    def latest_step(self):
        return self.manager.latest_step()

    def save(self, step: int, state, meta: dict) -> None:
        host = jax.device_get(state)
        params = host.full_params() if hasattr(host, "full_params") else host.params
        args = ocp.args.Composite(
            params=ocp.args.StandardSave(params),
            state=ocp.args.StandardSave(flatten(host)),
            meta=ocp.args.JsonSave(meta),
        )
        if int(step) in self.manager.all_steps():  # select_best rewrites a stage's last step
            self.manager.delete(int(step))
        self.manager.save(int(step), args=args, force=True)
        self.manager.wait_until_finished()

    def restore(self, like, step: int | None = None):
        """(state, meta) of `step` (default: latest), into the structure of `like`."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        abstract = {k: jax.ShapeDtypeStruct(v.shape, v.dtype) for k, v in flatten(like).items()}
        out = self.manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()))
        return unflatten(like, out["state"]), out["meta"]

    def close(self):
        self.manager.close()


def load_params(stage_dir, step: int | None = None) -> dict:
    """The online parameters saved in a stage directory (its latest checkpoint by default)."""
    directory = Path(stage_dir).resolve() / "checkpoints"
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False),
                               item_names=("params", "state", "meta")) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        out = mngr.restore(step, args=ocp.args.Composite(params=ocp.args.StandardRestore()))
    return jax.tree.map(np.asarray, out["params"])


def read_meta(stage_dir, step: int | None = None) -> dict:
    directory = Path(stage_dir).resolve() / "checkpoints"
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False),
                               item_names=("params", "state", "meta")) as mngr:
        step = mngr.latest_step() if step is None else step
        out = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
    return out["meta"]
