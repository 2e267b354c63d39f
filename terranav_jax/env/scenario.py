"""Scenarios as data: one YAML file fully describes a terrain generator and its task.

A scenario file is validated on load (unknown key, wrong type, impossible range: each error
names the key). The numbers then become a `ScenarioParams` pytree of arrays, so every
scenario runs through the same compiled env (gymnax-style: params apart from state).

Ranges are written ``[low, high]`` and sampled uniformly per episode; counts are integer
ranges capped by the fixed number of slots (``MAX_FEATURES`` per terrain feature kind, and
the model's obstacle slots).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import yaml
from flax import struct

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "configs" / "scenarios"
MAX_FEATURES = 8  # slots per terrain feature kind (slopes, boulders, pits, ponds)
FEATURE_WINDOW = 40  # cells of the patch each terrain feature is drawn on (terrain.py)
FLOAT32_LIMIT = 1e6  # any scenario number beyond this is a typo (and would overflow float32 sums)


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the key."""


Range = tuple[float, float]
IntRange = tuple[int, int]


@dataclasses.dataclass(frozen=True)
class Roughness:
    amplitude: float = 0.0  # metres, peak of the multi-scale noise
    scales: tuple[float, ...] = (8.0, 3.0, 1.2)  # wavelengths in metres, coarse to fine


@dataclasses.dataclass(frozen=True)
class Mounds:
    """Protruding slopes (smooth, wide) or boulders (steep, narrow)."""

    count: IntRange = (0, 0)
    radius: Range = (1.0, 2.0)
    height: Range = (0.3, 0.8)
    sharpness: float = 0.0  # 0 is a smooth dome; larger is flat-topped and steeper-sided


@dataclasses.dataclass(frozen=True)
class Depressions:
    """Pits and ponds: circular (or elliptic) depressions of radius R (see terrain.py)."""

    count: IntRange = (0, 0)
    radius: Range = (1.0, 2.0)
    depth: Range = (0.5, 1.0)
    sharpness: float = 0.0  # 0 is a bowl; large values give a flat floor and steep walls
    aspect: Range = (1.0, 1.0)  # x/y stretch of the footprint (1 is circular)


@dataclasses.dataclass(frozen=True)
class Solids:
    """Obstacle solids (pillars, tree trunks: cylinders; boxes)."""

    count: IntRange = (0, 0)
    radius: Range = (0.2, 0.3)  # cylinders: radius; boxes: half side
    height: Range = (1.0, 2.0)


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where features go: around the start-goal segment ('corridor') or anywhere ('uniform')."""

    mode: str = "corridor"
    spread: float = 3.0  # corridor half width (m)
    along: Range = (0.2, 0.85)  # fraction of the start-goal segment


@dataclasses.dataclass(frozen=True)
class StartGoal:
    distance: Range = (15.0, 25.0)
    margin: float = 3.0  # keep start and goal this far from the field's edge
    clearance: float = 1.5  # no feature footprint within this distance of start or goal
    heading_noise_deg: float = 30.0  # start heading = bearing to goal + U(-x, x)
    mode: str = "random"  # 'random' or 'centreline' (starts spread on the line x = const)
    centreline_points: int = 10


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str = "custom"
    description: str = ""
    ground_level: float = 1.5  # nominal ground height (m) inside the [0, z_max] field
    roughness: Roughness = Roughness()
    slopes: Mounds = Mounds(radius=(3.0, 6.0), height=(0.3, 0.8), sharpness=0.0)
    boulders: Mounds = Mounds(radius=(0.8, 1.4), height=(0.5, 1.0), sharpness=6.0)
    pits: Depressions = Depressions()
    ponds: Depressions = Depressions(radius=(1.5, 3.0), depth=(0.15, 0.3), sharpness=10.0)
    pillars: Solids = Solids(radius=(0.15, 0.3), height=(1.0, 2.0))
    trees: Solids = Solids(radius=(0.1, 0.25), height=(2.0, 4.0))
    boxes: Solids = Solids(radius=(0.3, 0.6), height=(0.6, 1.2))
    placement: Placement = Placement()
    start_goal: StartGoal = StartGoal()
    max_steps: int = 400
    # Not a YAML key: the members (weight, low, high) of a distribution (env/distribution.py);
    # empty for a single scene.
    variants: tuple = ()


# ---------------------------------------------------------------- validation
def _check_range(key: str, value, kind=float, low=None, high=None):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ScenarioError(f"{key}: expected a [low, high] pair, got {value!r}")
    out = tuple(_check_scalar(f"{key}[{i}]", v, kind, low, high) for i, v in enumerate(value))
    if out[0] > out[1]:
        raise ScenarioError(f"{key}: low {out[0]} is above high {out[1]}")
    return out


def _check_scalar(key: str, value, kind=float, low=None, high=None):
    if kind is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    if kind is int and not float(value).is_integer():
        raise ScenarioError(f"{key}: expected an integer, got {value!r}")
    value = kind(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    if abs(value) > FLOAT32_LIMIT:
        raise ScenarioError(f"{key}: {value!r} is too large (scenario numbers become float32; at most {FLOAT32_LIMIT:g})")
    if low is not None and value < low:
        raise ScenarioError(f"{key}: {value} is below the minimum {low}")
    if high is not None and value > high:
        raise ScenarioError(f"{key}: {value} is above the maximum {high}")
    return value


def _build(cls, data, prefix: str):
    if not isinstance(data, dict):
        raise ScenarioError(f"{prefix or 'scenario'}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "variants"}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ScenarioError(f"{path}: unknown key (known: {', '.join(fields)})")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            base = dataclasses.asdict(getattr(cls(), key))
            base.update(value if isinstance(value, dict) else {"__bad__": value})
            if "__bad__" in base:
                raise ScenarioError(f"{path}: expected a mapping, got {value!r}")
            kwargs[key] = _build(hint, base, path)
        elif hint == Range:
            kwargs[key] = _check_range(path, value, float)
        elif hint == IntRange:
            kwargs[key] = _check_range(path, value, int, low=0)
        elif hint == tuple[float, ...]:
            if not isinstance(value, (list, tuple)) or not value:
                raise ScenarioError(f"{path}: expected a non-empty list of numbers, got {value!r}")
            kwargs[key] = tuple(_check_scalar(f"{path}[{i}]", v, float, low=1e-3) for i, v in enumerate(value))
        elif hint is int:
            kwargs[key] = _check_scalar(path, value, int)
        elif hint is float:
            kwargs[key] = _check_scalar(path, value, float)
        else:
            kwargs[key] = _check_scalar(path, value, str)
    return cls(**kwargs)


def validate(sc: Scenario, *, half_extent: float = 20.0, z_max: float = 4.0,
             n_cylinders: int = 6, n_boxes: int = 4, cell: float = 40.0 / 127) -> Scenario:
    """Checks ranges that make no sense for the world they run in."""
    def fail(key, msg):
        raise ScenarioError(f"{key}: {msg}")

    max_radius = 0.5 * FEATURE_WINDOW * cell  # features are drawn on a fixed patch of cells

    for name in ("slopes", "boulders", "pits", "ponds"):
        feat = getattr(sc, name)
        if feat.count[1] > MAX_FEATURES:
            fail(f"{name}.count", f"at most {MAX_FEATURES} {name} per scene, got {feat.count[1]}")
        if feat.radius[0] <= 0:
            fail(f"{name}.radius", "must be positive")
        if feat.sharpness < 0:
            fail(f"{name}.sharpness", "must be >= 0")
        if feat.radius[1] * max(1.0, getattr(feat, "aspect", (1.0, 1.0))[1]) > max_radius:
            fail(f"{name}.radius", f"at most {max_radius:.2f} m (the feature patch of terrain.WINDOW cells)")
    for name in ("pits", "ponds"):
        if getattr(sc, name).depth[1] > sc.ground_level:
            fail(f"{name}.depth", f"deeper than ground_level {sc.ground_level}: the pit floor would leave the field")
        if getattr(sc, name).aspect[0] <= 0:
            fail(f"{name}.aspect", "must be positive")
    if sc.pillars.count[1] + sc.trees.count[1] > n_cylinders:
        fail("pillars.count", f"pillars + trees may use at most {n_cylinders} cylinder slots")
    if sc.boxes.count[1] > n_boxes:
        fail("boxes.count", f"at most {n_boxes} box slots")
    for name in ("pillars", "trees", "boxes"):
        s = getattr(sc, name)
        if s.radius[0] <= 0 or s.height[0] <= 0:
            fail(f"{name}.radius", "radius and height must be positive")
    if not 0 < sc.ground_level < z_max:
        fail("ground_level", f"must lie inside (0, {z_max})")
    top = sc.ground_level + sc.roughness.amplitude + sc.slopes.height[1] + sc.boulders.height[1]
    if top > z_max:
        fail("boulders.height", f"ground + roughness + slopes + boulders reach {top:.2f} m, above z_max {z_max}")
    sg = sc.start_goal
    usable = 2 * (half_extent - sg.margin)
    if sg.margin < 0 or sg.margin >= half_extent:
        fail("start_goal.margin", f"must lie in [0, {half_extent})")
    if sg.distance[0] <= 0:
        fail("start_goal.distance", "must be positive")
    if sg.distance[1] > usable:
        fail("start_goal.distance", f"a goal {sg.distance} m away cannot fit in a {usable:.1f} m usable field")
    if sg.mode not in ("random", "centreline"):
        fail("start_goal.mode", f"must be 'random' or 'centreline', got {sg.mode!r}")
    if sg.centreline_points < 1:
        fail("start_goal.centreline_points", "must be at least 1")
    if sc.placement.mode not in ("corridor", "uniform"):
        fail("placement.mode", f"must be 'corridor' or 'uniform', got {sc.placement.mode!r}")
    if not 0 <= sc.placement.along[0] <= sc.placement.along[1] <= 1:
        fail("placement.along", "must lie in [0, 1]")
    if sc.max_steps < 1:
        fail("max_steps", "must be at least 1")
    return sc


def from_dict(data: dict, **world) -> Scenario:
    return validate(_build(Scenario, data, ""), **world)


def parse_override(text: str):
    """'a.b=value' -> (('a', 'b'), value) with the value read as YAML (safe)."""
    if "=" not in text:
        raise ScenarioError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        return tuple(key.strip().split(".")), yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise ScenarioError(f"override {text!r}: the value is not valid YAML ({_yaml_problem(e)})") from None


def _yaml_problem(e: Exception) -> str:
    problem = getattr(e, "problem", None) or str(e).strip().splitlines()[0]
    mark = getattr(e, "problem_mark", None)
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else problem


def set_nested(data: dict, path: tuple[str, ...], value) -> dict:
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"{'.'.join(path)}: {part} is not a mapping")
    node[path[-1]] = value
    return data


def load_scenario(name_or_path: str | Path, overrides: dict | None = None, nested: bool = True,
                  **world) -> Scenario:
    """A shipped scenario name (see configs/scenarios) or a YAML path, plus {dotted.key: value}.

    The file may describe a distribution (ranges of any number, a choice of modes, or a
    weighted mixture of scenarios: env/distribution.py); ``nested=False`` refuses a mixture
    (a mixture's members)."""
    from terranav_jax.env import distribution

    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
        raise ScenarioError(f"scenario {str(name_or_path)!r} not found (shipped: {', '.join(known)})")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: not valid YAML: {_yaml_problem(e)}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: top level must be a mapping")
    data.setdefault("name", path.stem)
    try:
        if "mixture" in data:
            if not nested:
                raise ScenarioError("mixture: a mixture's member may not be a mixture itself")
            load = lambda ref, ovr, nested: load_scenario(ref, ovr, nested, **world)  # noqa: E731
            return distribution.mixture_scenario(path, data, dict(overrides or {}), load, **world)
        for key, value in (overrides or {}).items():
            set_nested(data, tuple(key.split(".")) if isinstance(key, str) else key, value)
        return distribution.ranged_scenario(data, **world)
    except ScenarioError as e:
        raise ScenarioError(f"{path.name}: {e}") from None


def _ends(sc: Scenario) -> list[Scenario]:
    """Every member of a distribution at either end of its ranges (the scenario itself if plain)."""
    return [m for _, lo, hi in sc.variants for m in (lo, hi)] or [sc]


def has_flat_terrain(sc: Scenario) -> bool:
    """True when every episode's terrain is one plane (z = ground_level everywhere): no
    roughness and no slopes, boulders, pits or ponds in any member of a distribution, at
    either end of its ranges. The env's cameras then use the exact ray-plane caster."""

    def relief(m: Scenario) -> bool:
        mounds = any(f.count[1] > 0 and f.height[1] > 0 for f in (m.slopes, m.boulders))
        hollows = any(f.count[1] > 0 and f.depth[1] > 0 for f in (m.pits, m.ponds))
        return m.roughness.amplitude > 0 or mounds or hollows

    return not any(relief(m) for m in _ends(sc))


def has_solids(sc: Scenario) -> bool:
    """True when some episode can hold an obstacle solid (pillar, tree trunk or box): a count
    above 0 in any member of a distribution, at either end of its ranges. Without them every
    obstacle slot is inactive, and the env's sensors skip the slots (the same readings)."""
    return any(max(m.pillars.count[1], m.trees.count[1], m.boxes.count[1]) > 0 for m in _ends(sc))


def solid_slots(sc: Scenario, n_cylinders: int, n_boxes: int) -> tuple[int, ...]:
    """The obstacle slots some episode can fill, in slot order (cylinder slots first, then box
    slots, as `ModelSpec.obstacle_kinds`): `terrain._obstacles` gives pillars, then tree trunks,
    the first cylinder slots and boxes the first box slots, so a scene fills at most the first
    max(pillars) + max(trees) cylinder and max(boxes) box slots, over every member of a
    distribution at either end of its ranges. The env's sensors look at these slots only: the
    others are inactive in every episode and can hide nothing (the same readings, less work)."""
    top = lambda rows: max(int(math.floor(float(r[1]) + 1.0 - 1e-4)) for r in rows)  # noqa: E731  (terrain's count)
    ends = _ends(sc)
    n_cyl = min(n_cylinders, top(m.pillars.count for m in ends) + top(m.trees.count for m in ends))
    n_box = min(n_boxes, top(m.boxes.count for m in ends))
    return tuple(range(n_cyl)) + tuple(range(n_cylinders, n_cylinders + n_box))


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


# ---------------------------------------------------------------- as arrays
@struct.dataclass
class ScenarioParams:
    """The numbers of a Scenario as arrays: traced, so scenarios share one compile."""

    ground_level: jnp.ndarray
    rough_amp: jnp.ndarray
    rough_scales: jnp.ndarray  # (3,) wavelengths; missing scales get amplitude 0
    rough_weights: jnp.ndarray  # (3,)
    mounds: jnp.ndarray  # (2, 7): [count_lo, count_hi, r_lo, r_hi, h_lo, h_hi, sharpness] slopes, boulders
    hollows: jnp.ndarray  # (2, 9): [... depth ..., sharpness, aspect_lo, aspect_hi] pits, ponds
    solids: jnp.ndarray  # (3, 6): [count_lo, count_hi, r_lo, r_hi, h_lo, h_hi] pillars, trees, boxes
    corridor: jnp.ndarray  # bool: corridor (True) or uniform placement
    spread: jnp.ndarray
    along: jnp.ndarray  # (2,)
    distance: jnp.ndarray  # (2,)
    margin: jnp.ndarray
    clearance: jnp.ndarray
    heading_noise: jnp.ndarray  # radians
    centreline: jnp.ndarray  # bool
    centreline_points: jnp.ndarray
    max_steps: jnp.ndarray
    # int32: the centreline lane of a reset (0 .. centreline_points-1), or -1 to draw it from
    # the reset key. Not in the YAML: the centreline protocol sets it per episode.
    lane: jnp.ndarray


N_SCALES = 3


def to_params(sc: Scenario) -> ScenarioParams:
    f = lambda x: jnp.asarray(x, jnp.float32)
    scales = list(sc.roughness.scales)[:N_SCALES]
    weights = [1.0 / (i + 1) for i in range(len(scales))]
    scales += [1.0] * (N_SCALES - len(scales))
    weights += [0.0] * (N_SCALES - len(weights))
    weights = np.asarray(weights) / max(sum(weights), 1e-9)
    mound = lambda m: [*m.count, *m.radius, *m.height, m.sharpness]
    hollow = lambda d: [*d.count, *d.radius, *d.depth, d.sharpness, *d.aspect]
    solid = lambda s: [*s.count, *s.radius, *s.height]
    sg = sc.start_goal
    return ScenarioParams(
        ground_level=f(sc.ground_level),
        rough_amp=f(sc.roughness.amplitude),
        rough_scales=f(scales),
        rough_weights=f(weights),
        mounds=f([mound(sc.slopes), mound(sc.boulders)]),
        hollows=f([hollow(sc.pits), hollow(sc.ponds)]),
        solids=f([solid(sc.pillars), solid(sc.trees), solid(sc.boxes)]),
        corridor=jnp.asarray(sc.placement.mode == "corridor"),
        spread=f(sc.placement.spread),
        along=f(sc.placement.along),
        distance=f(sg.distance),
        margin=f(sg.margin),
        clearance=f(sg.clearance),
        heading_noise=f(np.deg2rad(sg.heading_noise_deg)),
        centreline=jnp.asarray(sg.mode == "centreline"),
        centreline_points=jnp.asarray(sg.centreline_points, jnp.int32),
        max_steps=jnp.asarray(sc.max_steps, jnp.int32),
        lane=jnp.asarray(-1, jnp.int32),
    )
