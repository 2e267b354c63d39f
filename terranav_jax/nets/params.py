"""Parameter-tree helpers for the modal-separation curriculum (Table II): load and count.

`params` is the 'params' collection of `QNetwork`, i.e. a dict whose top-level keys are
module names ('pose', 'image', 'point', 'laser', 'rgb', 'policy'). Freezing is the trainer's
(`train.dqn.split_params`: frozen modules live outside the optimiser and the gradient).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import jax
import numpy as np


def _check_modules(params, modules: Iterable[str], what: str) -> None:
    missing = [m for m in modules if m not in params]
    if missing:
        raise KeyError(f"{what}: module(s) {missing} not in params (it has {sorted(params)})")


def _widened(path: str, leaf, src):
    """A source kernel with fewer input rows placed inside a zero kernel of the target's
    shape, or None when `src` cannot be widened to `leaf`. Only for 'policy' kernels: the
    LSTM's input kernels (ii/if/ig/io) read concat(image features, pose features), so the
    old rows go LAST; the head's hidden kernels read concat(trunk, current features), so
    they go FIRST. The zero rows make the widened policy compute exactly the source
    policy's Q-values until it learns to use the new features."""
    if np.ndim(leaf) != 2 or np.ndim(src) != 2 or np.shape(leaf)[1] != np.shape(src)[1]:
        return None
    rows, old = np.shape(leaf)[0], np.shape(src)[0]
    if old >= rows or leaf.dtype != src.dtype:
        return None
    lstm_input = "'lstm'" in path and any(f"'{g}'" in path for g in ("ii", "if", "ig", "io"))
    head_input = any(f"'{h}'" in path for h in ("value_hidden", "advantage_hidden"))
    if not (lstm_input or head_input):
        return None
    out = np.zeros(np.shape(leaf), np.dtype(leaf.dtype))
    if lstm_input:
        out[rows - old:] = np.asarray(src)
    else:
        out[:old] = np.asarray(src)
    return out


def load_modules(params: dict, source_params: dict, modules: Sequence[str]) -> dict:
    """`params` with the named top-level modules copied from `source_params`.

    Raises KeyError if a module is missing from either tree and ValueError if the copied
    module's structure or any leaf shape/dtype differs (e.g. another preset or encoder).
    One exception, for warm-starting the curriculum's policy: 'policy' may come from a
    network with fewer modalities; its input kernels are then widened with zero rows for
    the new features (see `_widened`), so the loaded network starts as the source policy.
    """
    _check_modules(params, modules, "load_modules target")
    _check_modules(source_params, modules, "load_modules source")
    loaded = dict(params)
    for name in modules:
        target, source = params[name], source_params[name]
        target_paths = {jax.tree_util.keystr(p): l for p, l in jax.tree_util.tree_leaves_with_path(target)}
        source_paths = {jax.tree_util.keystr(p): l for p, l in jax.tree_util.tree_leaves_with_path(source)}
        if target_paths.keys() != source_paths.keys():
            only_t = sorted(target_paths.keys() - source_paths.keys())
            only_s = sorted(source_paths.keys() - target_paths.keys())
            raise ValueError(
                f"module {name!r}: parameter names differ; only in target {only_t}, only in source {only_s}"
            )
        widened = {}
        for path, leaf in target_paths.items():
            src = source_paths[path]
            if np.shape(leaf) != np.shape(src) or leaf.dtype != src.dtype:
                wide = _widened(path, leaf, src) if name == "policy" else None
                if wide is None:
                    raise ValueError(
                        f"module {name!r}{path}: target {np.shape(leaf)} {leaf.dtype} != source {np.shape(src)} {src.dtype}"
                    )
                widened[path] = wide
        if widened:
            source = jax.tree_util.tree_map_with_path(
                lambda p, leaf: widened.get(jax.tree_util.keystr(p), leaf), source)
        loaded[name] = source
    return loaded


def count_params(params) -> int:
    """Number of scalars in a params tree (works on ShapeDtypeStructs too)."""
    return int(sum(np.prod(leaf.shape, dtype=np.int64) for leaf in jax.tree.leaves(params)))


def module_param_counts(params: dict) -> dict[str, int]:
    return {name: count_params(sub) for name, sub in params.items()}
