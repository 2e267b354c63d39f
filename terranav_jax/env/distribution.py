"""Scenario distributions: ranges or choices of any scenario key, and weighted mixtures of
scenarios, drawn per episode in-graph.

What a file may write
---------------------
* The range keys (feature counts, radii, heights, depths, ``placement.along``,
  ``start_goal.distance``) are ``[low, high]`` already and are drawn by the terrain generator.
* Any other number may be written ``[low, high]`` too (``max_steps``, ``ground_level``,
  ``roughness.amplitude``, a feature's ``sharpness``, ``placement.spread``,
  ``start_goal.heading_noise_deg``, ...): drawn uniformly per episode, integers inclusive.
* The two modes may be written as a choice of both values, ``placement.mode: [corridor,
  uniform]`` and ``start_goal.mode: [random, centreline]``: each drawn with probability 1/2.
* A *mixture* file lists scenarios (names or paths, with their own overrides) and weights::

      description: ...
      mixture:
        - {scenario: rugged_obstacle, weight: 2}
        - {scenario: rugged_obstacle, weight: 1, overrides: {placement.mode: uniform}}

  An episode first draws a member by weight, then that member's values. Members may have
  ranges; a member may not itself be a mixture. Overrides given to the loader apply to every
  member.

Both ends of every range are validated as whole scenarios (so each key's limits hold at
either end). Static parts must agree across members: ``roughness.scales`` fixes array shapes.

In arrays
---------
`ScenarioSpace` holds every member's low and high `ScenarioParams` (a leading member axis)
and the normalised weights; `sample_params(key, space)` draws one episode's ScenarioParams.
A plain scenario is the space of one member with low == high, which samples to exactly its own
params; `UGVEnv` keeps a plain scenario's ScenarioParams as they are (`env.params`), so its
programs, and their float rounding, stay those of a scenario without a distribution. The `Scenario` of a distribution (``env.scenario``) is
its first member's low end with the distribution's name and description, the largest
max_steps of any episode, and ``variants``: the members as (weight, low, high).
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from terranav_jax.env.scenario import (Scenario, ScenarioError, ScenarioParams, _check_scalar, from_dict,
                                       to_params)

CHOICES = {"placement.mode": ("corridor", "uniform"), "start_goal.mode": ("random", "centreline")}
MIXTURE_KEYS = ("name", "description", "mixture")
MEMBER_KEYS = ("scenario", "weight", "overrides")


# ---------------------------------------------------------------- reading
def split_ranges(data, cls=Scenario, prefix: str = ""):
    """A scenario mapping -> (low mapping, high mapping, whether any scalar key was a range)."""
    if not isinstance(data, dict):
        return data, data, False  # from_dict names the problem
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    low, high, ranged = {}, {}, False
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else key
        hint = hints.get(key) if key in fields else None
        if hint is not None and dataclasses.is_dataclass(hint) and isinstance(value, dict):
            lo, hi, r = split_ranges(value, hint, path)
        elif hint in (int, float) and isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise ScenarioError(f"{path}: a range is [low, high], got {value!r}")
            lo, hi = (_check_scalar(f"{path}[{i}]", v, hint) for i, v in enumerate(value))
            if lo > hi:
                raise ScenarioError(f"{path}: low {lo} is above high {hi}")
            r = True
        elif hint is str and isinstance(value, (list, tuple)):
            if path not in CHOICES:
                raise ScenarioError(f"{path}: a single string (only {', '.join(CHOICES)} may be a choice)")
            vals = [_check_scalar(f"{path}[{i}]", v, str) for i, v in enumerate(value)]
            if not 1 <= len(vals) <= 2 or len(set(vals)) != len(vals):
                raise ScenarioError(f"{path}: a choice lists one or both of {list(CHOICES[path])}, got {value!r}")
            lo, hi, r = vals[0], vals[-1], len(vals) == 2
        else:
            lo = hi = value
            r = False
        low[key], high[key] = lo, hi
        ranged = ranged or r
    return low, high, ranged


def distribution(name: str, description: str, variants) -> Scenario:
    """The Scenario of a distribution: variants are (weight, low, high) with weights > 0."""
    total = sum(w for w, _, _ in variants)
    variants = tuple((w / total, lo, hi) for w, lo, hi in variants)
    scales = variants[0][1].roughness.scales
    for i, (_, lo, _) in enumerate(variants):
        if lo.roughness.scales != scales:
            raise ScenarioError(f"mixture[{i}].roughness.scales: {list(lo.roughness.scales)} differs from the first "
                                f"member's {list(scales)} (every member of a mixture needs the same wavelengths)")
    first = variants[0][1]
    return dataclasses.replace(first, name=name, description=description or first.description,
                               max_steps=max(hi.max_steps for _, _, hi in variants), variants=variants)


def ranged_scenario(data: dict, **world) -> Scenario:
    """A scenario mapping whose scalar keys may be ranges or choices (module doc)."""
    low, high, ranged = split_ranges(data)
    lo = from_dict(low, **world)
    if not ranged:
        return lo
    hi = from_dict(high, **world)
    return distribution(lo.name, lo.description, ((1.0, lo, hi),))


def mixture_scenario(path: Path, data: dict, overrides: dict, load, **world) -> Scenario:
    """A mixture file (module doc); `load(name_or_path, overrides)` reads one member."""
    extra = [k for k in data if k not in MIXTURE_KEYS]
    if extra:
        raise ScenarioError(f"{extra[0]}: a mixture file has only {', '.join(MIXTURE_KEYS)} "
                            "(scene keys go in a member's overrides)")
    members = data["mixture"]
    if not isinstance(members, list) or not members:
        raise ScenarioError("mixture: expected a non-empty list of {scenario, weight, overrides}")
    variants = []
    for i, m in enumerate(members):
        p = f"mixture[{i}]"
        if not isinstance(m, dict) or "scenario" not in m:
            raise ScenarioError(f"{p}: expected a mapping with a scenario key, got {m!r}")
        bad = [k for k in m if k not in MEMBER_KEYS]
        if bad:
            raise ScenarioError(f"{p}.{bad[0]}: unknown key (known: {', '.join(MEMBER_KEYS)})")
        weight = _check_scalar(f"{p}.weight", m.get("weight", 1.0), float)
        if weight <= 0:
            raise ScenarioError(f"{p}.weight: must be positive, got {weight}")
        own = m.get("overrides") or {}
        if not isinstance(own, dict):
            raise ScenarioError(f"{p}.overrides: expected a mapping of dotted.key: value, got {own!r}")
        name = _check_scalar(f"{p}.scenario", m["scenario"], str)
        local = path.parent / name
        ref = local if Path(name).suffix in (".yaml", ".yml") and local.exists() else name
        try:
            sc = load(ref, {**own, **overrides}, nested=False)
        except ScenarioError as e:
            raise ScenarioError(f"{p}: {e}") from None
        for w, lo, hi in sc.variants or ((1.0, sc, sc),):
            variants.append((weight * w, lo, hi))
    name = data.get("name", path.stem)
    return distribution(_check_scalar("name", name, str), _check_scalar("description", data.get("description", ""), str),
                        variants)


# ---------------------------------------------------------------- in arrays
@struct.dataclass
class ScenarioSpace:
    """A scenario distribution as arrays: K members' low and high ScenarioParams (every leaf
    with a leading K axis) and their weights. ``lane`` is passed through to the episode's
    ScenarioParams (the centreline protocol sets it per episode)."""

    low: ScenarioParams
    high: ScenarioParams
    weights: jnp.ndarray  # (K,) summing to 1
    lane: jnp.ndarray  # int32, -1: drawn by the reset key


def to_space(sc: Scenario) -> ScenarioSpace:
    variants = sc.variants or ((1.0, sc, sc),)
    stack = lambda trees: jax.tree.map(lambda *a: jnp.stack(a), *trees)  # noqa: E731
    return ScenarioSpace(low=stack([to_params(lo) for _, lo, _ in variants]),
                         high=stack([to_params(hi) for _, _, hi in variants]),
                         weights=jnp.asarray([w for w, _, _ in variants], jnp.float32),
                         lane=jnp.asarray(-1, jnp.int32))


def nominal_params(space: ScenarioSpace) -> ScenarioParams:
    """The first member's low end (shapes and a safe value for slots that run no episode)."""
    return jax.tree.map(lambda a: a[0], space.low).replace(lane=space.lane)


def sample_params(key, space: ScenarioSpace) -> ScenarioParams:
    """One episode's ScenarioParams: a member by weight, then every ranged value uniformly
    (floats in [low, high], integers in low..high, a two-way choice with probability 1/2).
    Where low == high the value is exactly low."""
    k_member, k_value = jax.random.split(key)
    k = space.weights.shape[0]
    i = jax.random.choice(k_member, k, p=space.weights) if k > 1 else 0
    lo_leaves, tree = jax.tree.flatten(jax.tree.map(lambda a: a[i], space.low))
    hi_leaves = jax.tree.leaves(jax.tree.map(lambda a: a[i], space.high))
    keys = jax.random.split(k_value, len(lo_leaves))
    out = []
    for kk, lo, hi in zip(keys, lo_leaves, hi_leaves):
        u = jax.random.uniform(kk, jnp.shape(lo))
        if lo.dtype == jnp.bool_:
            v = jnp.where(lo == hi, lo, u < 0.5)
        elif jnp.issubdtype(lo.dtype, jnp.integer):
            v = jnp.clip(lo + jnp.floor(u * (hi - lo + 1).astype(jnp.float32)).astype(lo.dtype), lo, hi)
        else:
            v = lo + u * (hi - lo)
        out.append(v)
    return jax.tree.unflatten(tree, out).replace(lane=space.lane)
