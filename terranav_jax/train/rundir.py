"""The run folder: where a run and its stages live, what a resumed run may change, and the one
API that reads a run back (`RunFolder`, `StageFolder`: train --resume, evaluate, export and the
report read runs through it).

  <out_dir>/<name>-<timestamp>/      one run (and a <name>-latest link to it)
    config.yaml                      the resolved config (every stage fully written out)
    train.lock                       held (flock) by the one process training the run
    summary.json                     per stage: wall time, env steps, env-steps/s, greedy eval
    <stage>/                         one stage (train/run.py lists its files)
    <stage>/restart_<r>/             restarts > 1: each restart's own files
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime as _dt
import fcntl
import functools
import json
import os
from pathlib import Path

import yaml

from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train import files
from terranav_jax.train.config import ConfigError, RunConfig, StageConfig, flat_stage, to_dict
from terranav_jax.train.resolve import net_config


def new_run_dir(cfg: RunConfig) -> Path:
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out / f"{cfg.name}-{stamp}"
    n = 1
    while run_dir.exists():
        n += 1
        run_dir = out / f"{cfg.name}-{stamp}-{n}"
    create_run_dir(cfg, run_dir)
    link = out / f"{cfg.name}-latest"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(run_dir.name)
    except OSError:
        pass
    return run_dir


def create_run_dir(cfg: RunConfig, run_dir) -> Path:
    """A new run folder at a path of the caller's choosing (its config.yaml written)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True)
    files.write_text(run_dir / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return run_dir


@contextlib.contextmanager
def training_lock(run_dir):
    """Holds the run folder for this process while it trains, so that a second `train --resume`
    or `reproduce` on the same folder stops with a one-line error instead of writing the same
    checkpoints and logs. An flock: the kernel drops it when the process ends, however it ends,
    so a crash leaves no stale lock (the file itself stays, holding the last holder's pid)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "train.lock"
    f = open(path, "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            raise files.RunFileError(f"{run_dir}: another process (pid {holder}) is training this run; "
                                     f"wait for it or stop it") from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        yield path
    finally:
        f.close()  # closing the file releases the flock


def read_config(run_dir, overrides: list[str] | None = None) -> RunConfig:
    """The one reader of a run folder's config.yaml (train --resume, evaluate, export, report):
    the resolved config, type-checked (not validated: a finished run's sources may be gone),
    with `overrides` (key=value) applied. Errors are one ConfigError line naming the file."""
    from terranav_jax.train.config import apply_overrides, build_config, nest_stage

    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise ConfigError(f"{str(run_dir)!r} has no config.yaml (not a run folder)")
    try:
        data = files.read_yaml(path)
    except files.RunFileError as e:
        raise ConfigError(str(e)) from None
    if isinstance(data, dict) and isinstance(data.get("stages"), list):
        # a run written before the config had sections names each stage key alone: nest them
        data = {**data, "stages": [nest_stage(s) if isinstance(s, dict) else s for s in data["stages"]]}
    try:
        return build_config(apply_overrides(data, overrides or []))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def read_run_config(run_dir, overrides: list[str] | None = None) -> RunConfig:
    """A run's saved config (`read_config`), validated for training on, with `overrides` applied
    and written back: a resumed stage checks that its checkpoint's config allows the change
    (`check_resume_config`)."""
    from terranav_jax.train.validate import validate

    path = Path(run_dir) / "config.yaml"
    try:
        cfg = read_config(run_dir, overrides)
    except ConfigError as e:
        raise ConfigError(f"--resume: {e}") from None
    validate(cfg, check_sources=True)
    if overrides:  # refuse what no checkpoint allows before anything is written or compiled
        check_resume(Path(run_dir), cfg)
        files.write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return cfg


def check_resume(run_dir: Path, cfg: RunConfig) -> None:
    """`check_resume_config` for every unfinished stage (and restart) of a run that has a
    checkpoint, against its newest one."""
    for i, stage in enumerate(cfg.stages):
        if (run_dir / stage.name / "done.json").exists():
            continue
        # a stage with restarts resumes its restarts only (its own folder gets the kept one's copy)
        dirs = ([(stage_directory(run_dir, stage), stage.for_restart(0))] if stage.selection.restarts == 1 else
                [(stage_directory(run_dir, stage, r), stage.for_restart(r)) for r in range(stage.selection.restarts)])
        for d, as_run in dirs:
            steps = ckpt_lib.complete_steps(d / "checkpoints")
            if not steps or (d / "done.json").exists():
                continue
            try:
                meta = ckpt_lib.read_meta(d, steps[-1])
            except Exception:  # noqa: BLE001 - unreadable: the restore reports it and falls back
                continue
            check_resume_config(meta.get("stage_config"), stage_record(cfg, as_run), f"stages[{i}]({stage.name})",
                                steps[-1])


# Keys a resumed stage may change against its checkpoint; every other key fixes the state's
# shapes (num_envs, buffer_size, the network, the sensors) or what the saved steps meant.
RESUME_MAY_CHANGE = ("iterations", "lr", "lr_end", "max_grad_norm", "eval_every", "eval_episodes", "screen_episodes",
                     "screen_margin", "screen_floor", "screen_in_validation", "stop_decided", "checkpoint_every",
                     "success_bar", "select_best", "restarts", "concurrent_restarts", "stop_at")


def stage_record(cfg: RunConfig, stage: StageConfig) -> dict:
    """What a checkpoint remembers of its stage's config: every stage key by its own name (the
    sections opened out, as checkpoints before sections wrote it) and the network."""
    import json

    record = flat_stage(to_dict(dataclasses.replace(cfg, stages=(stage,)))["stages"][0])
    record["net"] = dataclasses.asdict(net_config(cfg, stage))
    return json.loads(json.dumps(record))  # as the checkpoint's JSON meta reads back (lists, not tuples)


# stage keys whose default changed after they were added: the value before the key existed
LEGACY_DEFAULTS = {"lattice_reading": "simultaneous"}


@functools.lru_cache(maxsize=1)
def _stage_defaults() -> dict:
    import json

    record = flat_stage(to_dict(RunConfig(stages=(StageConfig(name="default"),)))["stages"][0])
    return json.loads(json.dumps(record))


def check_resume_config(saved: dict | None, current: dict, where: str, step: int) -> None:
    """ConfigError naming the keys when a resumed stage's config differs from its checkpoint's
    in anything but RESUME_MAY_CHANGE."""
    if saved is None:  # a checkpoint from before configs were recorded: the restore checks shapes
        return
    # a key added to the config since the checkpoint was written reads what the code did
    # before the key existed: its default, or LEGACY_DEFAULTS where the default has changed
    saved = {**{k: v for k, v in {**_stage_defaults(), **LEGACY_DEFAULTS}.items() if k not in saved}, **saved}
    changed = sorted(k for k in set(saved) | set(current)
                     if k not in RESUME_MAY_CHANGE and saved.get(k) != current.get(k))
    if changed:
        shown = "; ".join(f"{k}: {saved.get(k)!r} in the checkpoint, {current.get(k)!r} now" for k in changed)
        raise ConfigError(f"{where}: --resume: the checkpoint at iteration {step} was made with another config "
                          f"({shown}). Only {', '.join(RESUME_MAY_CHANGE)} may change on resume; start a new run "
                          f"for the rest")


def source_dir(run_dir: Path, cfg: RunConfig, src: str) -> Path:
    names = [s.name for s in cfg.stages]
    return run_dir / src if src in names else Path(src)


def stage_directory(run_dir: Path, stage: StageConfig, restart: int | None = None) -> Path:
    """<run>/<stage>, or <run>/<stage>/restart_<r> for one of its restarts."""
    return run_dir / stage.name if restart is None else run_dir / stage.name / f"restart_{restart}"


def check_stage_paths(run_dir: Path, cfg: RunConfig) -> None:
    """A stage folder (or the run folder) that is a symlink to nothing cannot be written: say
    so by name before anything compiles, instead of mkdir's FileExistsError."""
    for path in [run_dir] + [run_dir / st.name for st in cfg.stages]:
        if path.is_symlink() and not path.exists():
            raise ConfigError(f"{path}: a symlink to {os.readlink(path)!r}, which does not exist; "
                              f"remove the link or point it at the stage's folder")


# ---------------------------------------------------------------- reading a run back
@dataclasses.dataclass(frozen=True)
class StageFolder:
    """One stage's folder (or one restart's): its checkpoints and what the trainer wrote."""

    dir: Path

    def restart(self, r: int) -> "StageFolder":
        return StageFolder(self.dir / f"restart_{r}")

    @property
    def checkpoints(self) -> list[int]:
        """The complete checkpoints' iterations, oldest first."""
        return ckpt_lib.complete_steps(self.dir / "checkpoints")

    @property
    def has_checkpoint(self) -> bool:
        return bool(self.checkpoints)

    def load_params(self, step: int | None = None) -> dict:
        """The stage's parameters: its newest readable checkpoint (or `step`)."""
        return ckpt_lib.load_params(self.dir, step)

    def _json(self, name: str) -> dict | None:
        path = self.dir / name
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text())
        except (json.JSONDecodeError, OSError):  # a half-written file of a killed run: absent
            return None

    def result(self) -> dict | None:
        """done.json: the finished stage's record (selected parameters, test evaluation, wall time)."""
        return self._json("done.json")

    def final_evaluation(self) -> dict | None:
        """eval_final.json: the test evaluation in the evaluate CLI's layout (metadata, `metrics`
        = metrics.episode_metrics, per-episode `records`)."""
        return self._json("eval_final.json")

    def best(self) -> dict | None:
        """best.json (select_best): {iteration, success_rate, avg_episode_reward} of the kept parameters."""
        return self._json("best.json")

    def rows(self, name: str) -> list[dict]:
        """A log's rows (episodes.csv, iterations.csv, evals.csv) as dicts of strings; [] if absent."""
        path = self.dir / name
        if not path.exists():
            return []
        with path.open(newline="") as f:
            return list(csv.DictReader(f))


@dataclasses.dataclass(frozen=True)
class RunFolder:
    """A training run's folder: its resolved config and its stages."""

    dir: Path
    config: RunConfig

    def stage(self, stage: StageConfig | str) -> StageFolder:
        name = stage if isinstance(stage, str) else stage.name
        return StageFolder(self.dir / name)

    def summary(self) -> dict | None:
        return StageFolder(self.dir)._json("summary.json")


def open_run(path) -> RunFolder:
    """The run folder at `path` (ConfigError naming the file when its config.yaml is missing or bad)."""
    return RunFolder(Path(path), read_config(path))
