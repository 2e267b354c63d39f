"""Training configuration: YAML files in `configs/`, `key=value` overrides, validation.

Schema (every key is optional; defaults below):

    name: curriculum            # run name: output goes to <out_dir>/<name>-<timestamp>/
    seed: 0
    out_dir: runs
    net_preset: cpu             # `paper` or `cpu` (terranav_jax.nets.PRESETS)
    net: {}                     # NetConfig overrides for every stage (e.g. lstm_hidden: 64)
    tensorboard: true
    defaults: {...}             # stage keys shared by every stage (a stage's own keys win)
    stages:                     # run in order; each is a StageConfig (fields below)
      - name: stage1_pose
        scenario: flat_open
        ...

Command-line overrides `key=value` (value parsed as YAML):
  * a top-level key: `seed=3`, `name=test`, `net.lstm_hidden=64`;
  * a stage key without prefix sets it in EVERY stage: `iterations=1000 num_envs=16`;
  * one stage: `stages.0.batch_size=64` or `stages.stage2_image.batch_size=64`;
  * nested keys: `stages.1.load.pose=runs/x/stage1_pose`, `scenario_overrides.max_steps=200`.

`load` maps a module ('pose', 'image', 'point', 'policy') to a source: the name of an
EARLIER stage of the same config (its final parameters in this run), or a path to a stage
directory of an earlier run (`runs/<run>/<stage>`; relative paths are relative to the
current directory). Everything is checked before anything is compiled, and every error
names the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import typing
from pathlib import Path
from typing import Any

import yaml

REPO_ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO_ROOT / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "curriculum.yaml"
NET_MODULES = ("pose", "image", "point", "laser", "rgb", "policy")
TRAIN_MODALITIES = ("pose", "image", "point", "laser", "rgb")  # laser / rgb: the Table VII baselines


NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")  # run and stage names: folder names, never '.' or '..'


class ConfigError(ValueError):
    """A training config or override is invalid; the message names the key."""


@dataclasses.dataclass(frozen=True)
class StageConfig:
    """One training stage (one row of Table II). Defaults are the pose stage's."""

    name: str = "stage"
    # task: scene, reward (Table II), what the network sees
    scenario: str = "flat_open"  # a shipped scenario name or a YAML path
    scenario_overrides: dict = dataclasses.field(default_factory=dict)  # {dotted.key: value}
    modalities: tuple[str, ...] = ("pose",)
    reward: str = "R1"  # R1 / R2 / R3 / R (terranav_jax.env.REWARD_PRESETS)
    r_goal: float = 500.0  # eq. 10: 500 in the pose stage, 1000 later
    r_overturn: float = 0.0  # terminal overturn penalty (0 = the paper's reward; RewardConfig)
    wheel_contact: str = "mjx"  # MJX wheel-terrain collider: "mjx" or "closest" (EnvConfig)
    lattice_reading: str = "simultaneous"  # Algorithm 1 as written, or "fastest_first" (actions.py)
    sensors: dict = dataclasses.field(default_factory=dict)  # sensor config overrides
    net: dict = dataclasses.field(default_factory=dict)  # NetConfig overrides for this stage
    # modal separation
    load: dict = dataclasses.field(default_factory=dict)  # module -> earlier stage name or stage dir
    freeze: tuple[str, ...] = ()  # modules whose parameters do not train
    # collection
    num_envs: int = 32
    resets_per_step: int = 0  # VecEnv reset slots per step; 0 = its default (num_envs / 8)
    iterations: int = 1500  # vectorised env steps (each is num_envs env steps)
    chunk_iterations: int = 250  # iterations per jitted call (host logs/checkpoints between)
    # learner (Table III)
    batch_size: int = 1024  # 1024 pose stage, 32 image/point stages
    updates_per_iteration: int = 1  # gradient steps per update round
    update_every: int = 1  # iterations between update rounds
    learning_starts: int = 2000  # env steps stored before the first update
    buffer_size: int = 200_000  # transitions
    buffer_dtype: str = "float16"  # storage of depth / points (pose is float32)
    lr: float = 1e-3
    # 'constant' (Table III) or 'linear': lr falls linearly to lr_end over the stage's
    # gradient steps (a stabiliser for the greedy policy late in a stage; our addition)
    lr_schedule: str = "constant"
    lr_end: float = 1e-4
    gamma: float = 0.9
    n_step: int = 1  # n-step returns (1 = the paper's one-step target); see replay.py
    double_dqn: bool = True
    huber_delta: float = 1.0
    max_grad_norm: float = 10.0  # 0 = no clipping
    reward_scale: float = 0.1  # rewards are multiplied by this before learning (logs are raw)
    target_update: str = "period"  # 'period' (hard copy) or 'polyak'
    target_period: int = 50  # gradient steps between hard copies
    tau: float = 0.005  # Polyak rate per gradient step
    eps_init: float = 0.6
    eps_min: float = 0.1
    eps_decay: float = 1e-4  # per env step, times (eps_init - eps_min)
    # evaluation (greedy) and checkpoints
    eval_episodes: int = 100  # at the end of the stage; 0 = none
    eval_every: int = 0  # iterations between evaluations during training; 0 = only at the end
    # With eval_every: the evaluations during training run on VALIDATION episodes (their own
    # key), and select_best makes the parameters of the best one (success rate, then mean
    # return) the stage's result: the final checkpoint (what later stages load) and the final
    # evaluation, which runs on the separate test episodes. DQN's greedy success oscillates
    # from chunk to chunk; this keeps the peak instead of wherever the last chunk landed.
    select_best: bool = False
    # Screening (our addition, for select_best): each validation evaluation first runs the
    # greedy policy on `screen_episodes` separate SCREENING episodes (their own key), and the
    # full validation runs only when the screen's success rate is at least the best validation
    # success so far minus `screen_margin`. A screen costs ~screen_episodes / eval_episodes of
    # a validation, so a finer eval_every grid (more candidates) costs about the same time.
    # 0 = no screen: every evaluation is a full validation.
    screen_episodes: int = 0
    screen_margin: float = 0.15
    checkpoint_every: int = 500  # iterations between checkpoints (also at the end and on Ctrl-C)
    # Restarts (our addition): train the stage this many times from the same start with
    # different training keys and keep the restart whose select_best parameters scored best
    # on the (shared) validation episodes; 1 = one run. Needs select_best. See run.run_restarts.
    restarts: int = 1
    success_bar: float = 0.0  # the bar for this stage, reported against the eval


@dataclasses.dataclass(frozen=True)
class RunConfig:
    name: str = "curriculum"
    seed: int = 0
    out_dir: str = "runs"
    net_preset: str = "cpu"
    net: dict = dataclasses.field(default_factory=dict)
    tensorboard: bool = True
    stages: tuple[StageConfig, ...] = ()


STAGE_FIELDS = {f.name: f for f in dataclasses.fields(StageConfig)}
RUN_FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
TOP_KEYS = set(RUN_FIELDS) | {"defaults"}


# ---------------------------------------------------------------- type checking
def _unknown(path: str, key: str, known) -> ConfigError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"{path}: unknown key{hint}; known keys: {', '.join(sorted(known))}")


def _coerce(path: str, value, hint):
    """Checks `value` against a field's type hint (int -> float allowed, '1e-3' -> float)."""
    origin = typing.get_origin(hint)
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


def _build_stage(data: dict, path: str) -> StageConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of stage keys, got {type(data).__name__}")
    hints = typing.get_type_hints(StageConfig)
    kwargs = {}
    for key, value in data.items():
        if key not in STAGE_FIELDS:
            raise _unknown(f"{path}.{key}", key, STAGE_FIELDS)
        kwargs[key] = _coerce(f"{path}.{key}", value, hints[key])
    return StageConfig(**kwargs)


def build_config(data: dict) -> RunConfig:
    """A config dict (YAML's shape) -> RunConfig, type-checked. Values are checked by `validate`."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: top level must be a mapping, got {type(data).__name__}")
    for key in data:
        if key not in TOP_KEYS:
            hint = " (a stage key: put it under `defaults:` or a stage)" if key in STAGE_FIELDS else ""
            err = _unknown(key, key, TOP_KEYS)
            raise ConfigError(str(err) + hint)
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f"defaults: expected a mapping, got {type(defaults).__name__}")
    for key in defaults:
        if key not in STAGE_FIELDS:
            raise _unknown(f"defaults.{key}", key, STAGE_FIELDS)
    stages_data = data.get("stages")
    if stages_data is None:
        stages_data = [{}]
    if not isinstance(stages_data, list) or not stages_data:
        raise ConfigError("stages: expected a non-empty list of stages")
    stages = []
    for i, st in enumerate(stages_data):
        if not isinstance(st, dict):
            raise ConfigError(f"stages[{i}]: expected a mapping, got {type(st).__name__}")
        merged = {**defaults, **st}
        if "name" not in merged:
            merged["name"] = f"stage{i + 1}"
        stages.append(_build_stage(merged, f"stages[{i}]"))
    hints = typing.get_type_hints(RunConfig)
    kwargs = {k: _coerce(k, v, hints[k]) for k, v in data.items() if k not in ("stages", "defaults")}
    run = RunConfig(**kwargs, stages=tuple(stages))
    if run.net_preset not in ("paper", "cpu"):
        raise ConfigError(f"net_preset: unknown preset {run.net_preset!r}; choose from ['cpu', 'paper']")
    for i, st in enumerate(run.stages):
        if not set(st.modalities) <= set(TRAIN_MODALITIES):
            raise ConfigError(f"stages[{i}]({st.name}).modalities: must be among {list(TRAIN_MODALITIES)}, "
                              f"got {list(st.modalities)}")
    from terranav_jax.train.resolve import resolve_sensors

    stages = tuple(dataclasses.replace(st, sensors=resolve_sensors(run, st)) for st in run.stages)
    return dataclasses.replace(run, stages=stages)


def to_dict(cfg: RunConfig) -> dict:
    """The resolved config as plain YAML-safe data (every stage fully written out)."""

    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        return v

    out = {f.name: plain(getattr(cfg, f.name)) for f in dataclasses.fields(RunConfig) if f.name != "stages"}
    out["stages"] = [{f.name: plain(getattr(s, f.name)) for f in dataclasses.fields(StageConfig)} for s in cfg.stages]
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
    if keys[0] not in STAGE_FIELDS:
        raise _unknown(path, keys[0], STAGE_FIELDS)
    if len(keys) > 1:
        if typing.get_type_hints(StageConfig)[keys[0]] is not dict:
            raise ConfigError(f"{path}: {keys[0]!r} is not a mapping")
        sub = stage.get(keys[0])
        stage[keys[0]] = dict(sub) if isinstance(sub, dict) else {}
        # scenario_overrides takes dotted keys as they are
        if keys[0] == "scenario_overrides":
            stage[keys[0]][".".join(keys[1:])] = value
            return
        _set(stage[keys[0]], keys[1:], value)
    else:
        stage[keys[0]] = value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Applies `key=value` strings to a config dict (YAML's shape); returns a new dict."""
    import copy

    data = copy.deepcopy(data or {})
    defaults = data.pop("defaults", None) or {}
    stages = data.get("stages")
    if stages is None:
        stages = [{}]
    if not isinstance(stages, list):
        raise ConfigError("stages: expected a list")
    stages = [{**defaults, **(s if isinstance(s, dict) else {})} for s in stages]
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
            for i, st in enumerate(stages):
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
        elif keys[0] in STAGE_FIELDS:
            for st in stages:
                _set_stage(st, keys, value, ".".join(keys))
        else:
            raise _unknown(".".join(keys), keys[0], TOP_KEYS | set(STAGE_FIELDS))
    data["stages"] = stages
    return data


def load_config(path=None, overrides: list[str] | None = None, check_sources: bool = True) -> RunConfig:
    """Reads a YAML file (default: configs/curriculum.yaml), applies overrides, validates."""
    data = read_yaml(path if path is not None else DEFAULT_CONFIG)
    cfg = build_config(apply_overrides(data, overrides or []))
    from terranav_jax.train.validate import validate

    validate(cfg, check_sources=check_sources)
    return cfg
