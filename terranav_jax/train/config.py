"""Training configuration: YAML files in `configs/`, `key=value` overrides, validation.

A run config (every key optional; the defaults are the dataclasses below):

    base: other.yaml            # optional: that file's config under this one (resolve_bases)
    name: curriculum            # run name: output goes to <out_dir>/<name>-<timestamp>/
    seed: 0
    out_dir: runs
    net_preset: cpu             # `paper` or `cpu` (terranav_jax.nets.PRESETS)
    net: {}                     # NetConfig overrides for every stage (e.g. lstm_hidden: 64)
    tensorboard: true
    defaults: {...}             # stage settings shared by every stage (a stage's own win)
    stages:                     # run in order; each a StageConfig, in sections:
      - name: stage1_pose
        base: FILE#STAGE        # optional: that stage (with its file's defaults) under this one
        task: {scenario: flat_open, modalities: [pose], reward: R1, ...}      # TaskConfig
        transfer: {load: {...}, freeze: [...]}                                # TransferConfig
        collection: {num_envs: 256, iterations: 400, ...}                     # CollectionConfig
        learner: {batch_size: 1024, lr: 0.001, gamma: 0.9, ...}               # LearnerConfig
        replay: {buffer_size: 200000, buffer_dtype: float16}                  # ReplayConfig
        selection: {eval_episodes: 100, eval_every: 50, select_best: true}    # SelectionConfig
        sensors: {...}          # sensor overrides (train/resolve.py)
        net: {...}              # NetConfig overrides for this stage

A section merges one key at a time (over `defaults`, or over a `base:` stage); `name`,
`sensors` and `net` are replaced whole. Each section checks its own values (`check`);
`validate.validate` checks what spans sections and stages.

Command-line overrides `key=value` (value parsed as YAML):
  * a top-level key: `seed=3`, `name=test`, `net.lstm_hidden=64`;
  * a stage key without a stage sets it in EVERY stage: `learner.batch_size=64`, or the
    shorthand `batch_size=64` (a key alone names its one section: keys are unique);
  * one stage: `stages.0.learner.batch_size=64`, `stages.stage2_image.batch_size=64`;
  * nested keys: `stages.1.transfer.load.pose=runs/x/stage1_pose`, `scenario_overrides.max_steps=200`.

`transfer.load` maps a module ('pose', 'image', 'point', 'policy') to a source: the name of an
EARLIER stage of the same config (its final parameters in this run), or a path to a stage
directory of an earlier run (`runs/<run>/<stage>`; relative paths are relative to the
current directory); or a list of sources, one per restart (`selection.restarts`): restart r
loads entry r. Everything is checked before anything is compiled, and every error
names the key.

Why no config library: the dataclasses are the schema (typed, frozen, hashable for jit),
and the hand code left is ~60 lines of type coercion whose errors name the key in one line;
OmegaConf's structured configs would replace that coercion but not the section merge, the
shorthand or the one-line messages, and they bring their own multi-line errors.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from pathlib import Path
from typing import Any

import yaml

from terranav_jax.train.schema import (CONFIG_DIR, DEFAULT_CONFIG, NAME_RE, NET_MODULES,  # noqa: F401
                                       RUN_FIELDS, SECTION_OF, SECTIONS, STAGE_FIELDS, TOP_KEYS, TRAIN_MODALITIES,
                                       CollectionConfig, ConfigError, LearnerConfig, ReplayConfig, RunConfig,
                                       SelectionConfig, StageConfig, TaskConfig, TransferConfig)


# ---------------------------------------------------------------- type checking
def _unknown(path: str, key: str, known) -> ConfigError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"{path}: unknown key{hint}; known keys: {', '.join(sorted(known))}")


def _coerce(path: str, value, hint):
    """Checks `value` against a field's type hint (int -> float allowed, '1e-3' -> float); a
    section (a dataclass) is built from its mapping."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {type(value).__name__} {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{path}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if hint is float:
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{path}: expected a number, got str {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if hint is dict:
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping, got {type(value).__name__} {value!r}")
        return dict(value)
    if origin is tuple:
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {type(value).__name__} {value!r}")
        return tuple(_coerce(f"{path}[{i}]", v, str) for i, v in enumerate(value))
    raise TypeError(f"no coercion for {hint}")  # pragma: no cover


def _build(cls, data, path: str):
    """A (frozen) config dataclass from its mapping, every key type-checked."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of {cls.__name__} keys, got {type(data).__name__}")
    fields = {f.name for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            if cls is StageConfig and key in SECTION_OF:
                raise ConfigError(f"{path}.{key}: a {SECTION_OF[key]} key: write it as {SECTION_OF[key]}: "
                                  f"{{{key}: ...}}")
            raise _unknown(f"{path}.{key}", key, fields)
        kwargs[key] = _coerce(f"{path}.{key}", value, hints[key])
    return cls(**kwargs)


def merge_stage(under: dict, over: dict) -> dict:
    """A stage mapping `over` on top of `under` (defaults, or a `base:` stage): a section's keys
    merge one by one; every other key (name, sensors, net) is replaced whole."""
    out = dict(under or {})
    for key, value in (over or {}).items():
        if key in SECTIONS and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def build_config(data: dict) -> RunConfig:
    """A config dict (YAML's shape, `base:` already resolved) -> RunConfig, type-checked.
    Values are checked by `validate`."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: top level must be a mapping, got {type(data).__name__}")
    for key in data:
        if key == "base":
            raise ConfigError("base: only a config file may name a base (load_config resolves it)")
        if key not in TOP_KEYS:
            hint = " (a stage key: put it under `defaults:` or a stage)" if key in STAGE_FIELDS or key in SECTION_OF else ""
            err = _unknown(key, key, TOP_KEYS)
            raise ConfigError(str(err) + hint)
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f"defaults: expected a mapping, got {type(defaults).__name__}")
    _build(StageConfig, {k: v for k, v in defaults.items() if k != "name"}, "defaults")  # names its keys
    stages_data = data.get("stages")
    if stages_data is None:
        stages_data = [{}]
    if not isinstance(stages_data, list) or not stages_data:
        raise ConfigError("stages: expected a non-empty list of stages")
    stages = []
    for i, st in enumerate(stages_data):
        if not isinstance(st, dict):
            raise ConfigError(f"stages[{i}]: expected a mapping, got {type(st).__name__}")
        merged = merge_stage(defaults, st)
        merged.setdefault("name", f"stage{i + 1}")
        stages.append(_build(StageConfig, merged, f"stages[{i}]"))
    hints = typing.get_type_hints(RunConfig)
    kwargs = {k: _coerce(k, v, hints[k]) for k, v in data.items() if k not in ("stages", "defaults")}
    run = RunConfig(**kwargs, stages=tuple(stages))
    if run.net_preset not in ("paper", "cpu"):
        raise ConfigError(f"net_preset: unknown preset {run.net_preset!r}; choose from ['cpu', 'paper']")
    for i, st in enumerate(run.stages):
        if not set(st.task.modalities) <= set(TRAIN_MODALITIES):
            raise ConfigError(f"stages[{i}]({st.name}).task.modalities: must be among {list(TRAIN_MODALITIES)}, "
                              f"got {list(st.task.modalities)}")
    from terranav_jax.train.resolve import resolve_sensors

    stages = tuple(dataclasses.replace(st, sensors=resolve_sensors(run, st)) for st in run.stages)
    return dataclasses.replace(run, stages=stages)


def _plain(v):
    if dataclasses.is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


def to_dict(cfg: RunConfig) -> dict:
    """The resolved config as plain YAML-safe data (every stage fully written out, in sections)."""
    return _plain(cfg)


def nest_stage(flat: dict) -> dict:
    """The shorthand undone: a stage mapping whose section keys stand alone (`batch_size: 64`)
    in sections (`learner: {batch_size: 64}`); sections and other keys are kept."""
    out: dict = {}
    for key, value in flat.items():
        if key in SECTION_OF and key not in STAGE_FIELDS:
            out.setdefault(SECTION_OF[key], {})[key] = value
        else:
            out[key] = merge_stage(out, {key: value})[key] if key in SECTIONS else value
    return out


def flat_stage(record: dict) -> dict:
    """A stage mapping with its sections opened out ({'learner': {'lr': ..}} -> {'lr': ..}): the
    keys are unique across sections, so this names every stage setting by its own name."""
    out = {}
    for key, value in record.items():
        if key in SECTIONS and isinstance(value, dict):
            out.update(value)
        else:
            out[key] = value
    return out


# ---------------------------------------------------------------- files and overrides
def read_yaml(path) -> dict:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"--config: file {str(path)!r} not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    return data or {}


def parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def _set(d: dict, keys: list[str], value):
    for k in keys[:-1]:
        nxt = d.get(k)
        if not isinstance(nxt, dict):
            nxt = {}
            d[k] = nxt
        d = nxt
    d[keys[-1]] = value


def _set_stage(stage: dict, keys: list[str], value, path: str):
    """Sets `keys` (a stage key, `section.key`, or a section key alone: the shorthand) in a
    stage mapping; mappings on the way are copied, and `scenario_overrides` takes dotted keys."""
    if keys[0] in SECTION_OF and keys[0] not in STAGE_FIELDS:
        keys = [SECTION_OF[keys[0]]] + keys
    if keys[0] not in STAGE_FIELDS:
        raise _unknown(path, keys[0], set(STAGE_FIELDS) | set(SECTION_OF))
    if len(keys) == 1:
        stage[keys[0]] = value
        return
    cls, target = StageConfig, stage
    if keys[0] in SECTIONS:
        cls = SECTIONS[keys[0]]
        target = dict(stage.get(keys[0]) or {})
        stage[keys[0]] = target
        fields = {f.name for f in dataclasses.fields(cls)}
        if keys[1] not in fields:
            raise _unknown(path, keys[1], fields)
        keys = keys[1:]
        if len(keys) == 1:
            target[keys[0]] = value
            return
    if typing.get_type_hints(cls)[keys[0]] is not dict:
        raise ConfigError(f"{path}: {keys[0]!r} is not a mapping")
    sub = target.get(keys[0])
    target[keys[0]] = dict(sub) if isinstance(sub, dict) else {}
    if keys[0] == "scenario_overrides":  # its keys are dotted scenario paths, kept as they are
        target[keys[0]][".".join(keys[1:])] = value
        return
    _set(target[keys[0]], keys[1:], value)


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Applies `key=value` strings to a config dict (YAML's shape); returns a new dict whose
    stages have the defaults merged in (and no `defaults:` key)."""
    import copy

    data = copy.deepcopy(data or {})
    defaults = data.pop("defaults", None) or {}
    stages = data.get("stages")
    if stages is None:
        stages = [{}]
    if not isinstance(stages, list):
        raise ConfigError("stages: expected a list")
    stages = [merge_stage(defaults, s if isinstance(s, dict) else {}) for s in stages]
    for text in overrides:
        keys, value = parse_override(text)
        if keys[0] == "stages":
            if len(keys) < 3:
                raise ConfigError(f"override {text!r}: use stages.<index or name>.<key>=value")
            sel = keys[1]
            names = [s.get("name", f"stage{i + 1}") for i, s in enumerate(stages)]
            if sel.isdigit() and int(sel) < len(stages):
                idx = int(sel)
            elif sel in names:
                idx = names.index(sel)
            else:
                raise ConfigError(f"override {text!r}: no stage {sel!r} (stages: {', '.join(names)}, "
                                  f"or an index 0..{len(stages) - 1})")
            _set_stage(stages[idx], keys[2:], value, ".".join(keys))
        elif keys[0] == "defaults":
            if len(keys) < 2:
                raise ConfigError(f"override {text!r}: use defaults.<key>=value")
            for st in stages:
                _set_stage(st, keys[1:], value, ".".join(keys))
        elif keys[0] in RUN_FIELDS:
            if len(keys) > 1:
                if RUN_FIELDS[keys[0]].type not in (dict, "dict"):
                    raise ConfigError(f"override {text!r}: {keys[0]!r} is not a mapping")
                sub = data.get(keys[0])
                data[keys[0]] = dict(sub) if isinstance(sub, dict) else {}
                _set(data[keys[0]], keys[1:], value)
            else:
                data[keys[0]] = value
        elif keys[0] in STAGE_FIELDS or keys[0] in SECTION_OF:
            for st in stages:
                _set_stage(st, keys, value, ".".join(keys))
        else:
            raise _unknown(".".join(keys), keys[0], TOP_KEYS | set(STAGE_FIELDS) | set(SECTION_OF))
    data["stages"] = stages
    return data


# ---------------------------------------------------------------- composition
def _base_file(ref: str, here: Path, key: str) -> Path:
    path = Path(ref)
    if not path.is_absolute():
        path = here / path
    if not path.exists():
        raise ConfigError(f"{key}: file {str(path)!r} not found")
    return path


def resolve_bases(data: dict, where: Path, seen: tuple = ()) -> dict:
    """A config file's mapping with its `base:` references filled in (paths relative to the
    file's folder `where`):

    * top level `base: FILE`: FILE's config under this one; `defaults` and `net` merge (a
      section key at a time), `stages` and every other key given here replace FILE's;
    * a stage's `base: FILE#STAGE` (or `#STAGE` for an earlier stage of this same file): that
      stage, with its file's defaults, under this stage's keys (a section key at a time).
    """
    if not isinstance(data, dict):
        return data
    data = dict(data)
    ref = data.pop("base", None)
    if ref is not None:
        if not isinstance(ref, str) or not ref:
            raise ConfigError(f"base: expected a config file path, got {ref!r}")
        path = _base_file(ref, where, "base")
        if path.resolve() in seen:
            raise ConfigError(f"base: {str(path)!r} is its own base (a cycle)")
        under = resolve_bases(read_yaml(path), path.parent, seen + (path.resolve(),))
        merged = dict(under)
        for key, value in data.items():
            if key == "defaults" and isinstance(value, dict):
                merged[key] = merge_stage(under.get("defaults") or {}, value)
            elif key == "net" and isinstance(value, dict):
                merged[key] = {**(under.get("net") or {}), **value}
            else:
                merged[key] = value
        data = merged
    stages = data.get("stages")
    if isinstance(stages, list):
        resolved: list = []  # a `#STAGE` base names an earlier stage of this file, already resolved
        for i, st in enumerate(stages):
            resolved.append(_stage_base(st, {**data, "stages": resolved}, where, seen, i))
        data["stages"] = resolved
    return data


def _stage_base(stage, data: dict, where: Path, seen: tuple, i: int):
    if not isinstance(stage, dict) or "base" not in stage:
        return stage
    stage = dict(stage)
    ref = stage.pop("base")
    key = f"stages[{i}].base"
    if not isinstance(ref, str) or "#" not in ref:
        raise ConfigError(f"{key}: expected FILE#STAGE (or #STAGE for a stage of this file), got {ref!r}")
    file_part, _, name = ref.partition("#")
    if file_part:
        path = _base_file(file_part, where, key)
        if path.resolve() in seen:
            raise ConfigError(f"{key}: {str(path)!r} is its own base (a cycle)")
        source = resolve_bases(read_yaml(path), path.parent, seen + (path.resolve(),))
    else:
        source = data
    found = [s for s in source.get("stages") or [] if isinstance(s, dict) and s.get("name") == name]
    if not found:
        names = [s.get("name") for s in source.get("stages") or [] if isinstance(s, dict)]
        raise ConfigError(f"{key}: no stage {name!r} in {file_part or 'this file before this stage'} "
                          f"(stages: {names})")
    return merge_stage(merge_stage(source.get("defaults") or {}, found[0]), stage)


def load_config(path=None, overrides: list[str] | None = None, check_sources: bool = True) -> RunConfig:
    """Reads a YAML file (default: configs/curriculum.yaml) and its bases, applies overrides,
    validates."""
    path = Path(path if path is not None else DEFAULT_CONFIG)
    data = resolve_bases(read_yaml(path), path.parent)
    cfg = build_config(apply_overrides(data, overrides or []))
    from terranav_jax.train.validate import validate

    validate(cfg, check_sources=check_sources)
    return cfg


__all__ = ["CONFIG_DIR", "DEFAULT_CONFIG", "NAME_RE", "NET_MODULES", "SECTIONS", "SECTION_OF", "TRAIN_MODALITIES",
           "CollectionConfig", "ConfigError", "LearnerConfig", "ReplayConfig", "RunConfig", "SelectionConfig",
           "StageConfig", "TaskConfig", "TransferConfig", "apply_overrides", "build_config", "flat_stage",
           "load_config", "merge_stage", "nest_stage", "parse_override", "read_yaml", "resolve_bases", "to_dict"]
