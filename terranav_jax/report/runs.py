"""Reading what the report is built from: training run folders and evaluation JSONs.

A training run folder (`runs/<name>-<timestamp>/`, written by `python -m terranav_jax.train`)
holds `config.yaml` and, per stage, `episodes.csv` (one row per finished training episode:
iteration, env_steps, env, success, ..., episode_return, episode_length, travelled),
`iterations.csv` (one row per iteration; `wall_s` filled at chunk ends), `eval_final.json`
and `done.json`. Only `config.yaml` and `episodes.csv` are required; the rest is used when
present. The folder is read through the trainer's own run-folder API (`train.rundir.open_run`),
so a config key that this version does not know is reported by name.

An evaluation is a JSON file written by `python -m terranav_jax.evaluate --json` (with its
`.npz` sidecar for trajectories and worlds).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from terranav_jax.policies import variant_of  # noqa: F401  (re-exported: the report's name for it)
from terranav_jax.train.resolve import net_config
from terranav_jax.train.rundir import open_run


@dataclasses.dataclass
class Stage:
    run: "Run"
    name: str
    scenario: str
    modalities: tuple[str, ...]
    variant: str
    freeze: tuple[str, ...]
    load: dict
    dir: Path
    returns: np.ndarray  # per training episode, in order of completion
    episode_iterations: np.ndarray
    log_iterations: np.ndarray  # (iteration, wall_s) pairs from iterations.csv
    log_wall_s: np.ndarray
    wall_s: float | None  # the stage's wall time (done.json, else the last wall_s logged)
    eval_final: dict | None  # the trainer's final greedy evaluation summary
    has_checkpoint: bool
    selected: dict | None = None  # select_best: {iteration, success_rate, ...} of the kept parameters

    @property
    def label(self) -> str:
        return f"{self.run.label}/{self.name}"


@dataclasses.dataclass
class Run:
    label: str
    dir: Path
    name: str
    stages: list[Stage]
    explicit_label: bool = False

    @property
    def final(self) -> Stage | None:
        return self.stages[-1] if self.stages else None


def _floats(rows, key, default=np.nan) -> np.ndarray:
    out = []
    for r in rows:
        v = r.get(key, "")
        try:
            out.append(float(v) if v not in ("", None) else default)
        except ValueError:
            out.append(default)
    return np.asarray(out, np.float64)


def read_run(path, label: str | None = None) -> Run:
    folder = open_run(path)  # the trainer's own reader: the same defaults, types and names
    cfg, path = folder.config, folder.dir
    run = Run(label=label or path.name, dir=path, name=cfg.name, stages=[], explicit_label=label is not None)
    for st in cfg.stages:
        net = net_config(cfg, st)
        mods = tuple(st.task.modalities)
        sf = folder.stage(st)
        episodes, iters = sf.rows("episodes.csv"), sf.rows("iterations.csv")
        wall = _floats(iters, "wall_s")
        it = _floats(iters, "iteration")
        ok = np.isfinite(wall) & np.isfinite(it)
        done, ev = sf.result(), sf.final_evaluation()
        wall_s = done.get("wall_s") if done else None
        if wall_s is None and ok.any():
            wall_s = float(wall[ok][-1])
        run.stages.append(Stage(
            run=run, name=st.name, scenario=st.task.scenario, modalities=mods,
            variant=variant_of(mods, net.image_encoder, net.use_lstm), freeze=tuple(st.transfer.freeze),
            load=dict(st.transfer.load), dir=sf.dir,
            returns=_floats(episodes, "episode_return"), episode_iterations=_floats(episodes, "iteration", 0.0),
            log_iterations=it[ok], log_wall_s=wall[ok], wall_s=wall_s,
            eval_final=ev.get("metrics") if ev else (done or {}).get("eval"),
            has_checkpoint=sf.has_checkpoint, selected=(done or {}).get("selected")))
    return run


def _load_json(path: Path) -> dict | None:
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


@dataclasses.dataclass
class Evaluation:
    path: Path
    data: dict
    label: str | None = None  # the run label when the checkpoint lies inside a given run

    @property
    def scenario(self) -> str:
        return self.data["scenario"]

    @property
    def protocol(self) -> str:
        return self.data.get("protocol", "random")

    @property
    def variant(self) -> str:
        return self.data.get("variant", self.data.get("policy", "?"))

    @property
    def metrics(self) -> dict:
        return self.data["metrics"]

    @property
    def npz(self) -> Path | None:
        name = self.data.get("npz")
        p = self.path.with_name(name) if name else self.path.with_suffix(".npz")
        return p if p.exists() else None

    @property
    def name(self) -> str:
        return self.label or self.variant

    def load_npz(self) -> dict[str, np.ndarray] | None:
        p = self.npz
        if p is None:
            return None
        with np.load(p) as z:
            return {k: z[k] for k in z.files}


def is_evaluation(path: Path) -> bool:
    if path.suffix != ".json":
        return False
    d = _load_json(path)
    return isinstance(d, dict) and "metrics" in d and "scenario" in d and "records" in d


def read_evaluation(path) -> Evaluation:
    path = Path(path)
    d = _load_json(path)
    if not (isinstance(d, dict) and "metrics" in d and "scenario" in d):
        raise ValueError(f"{path}: not an evaluation JSON (python -m terranav_jax.evaluate --json)")
    return Evaluation(path=path, data=d)


def collect(inputs: list[str]) -> tuple[list[Run], list[Evaluation], list[str]]:
    """Runs and evaluations from `[LABEL=]PATH` arguments; returns (runs, evals, problems).

    PATH is a run folder, an evaluation JSON, or a folder of evaluation JSONs. A run
    folder's own `evaluations/` subfolder is read too.
    """
    runs, evals, problems = [], [], []
    for text in inputs:
        label, _, p = text.partition("=") if "=" in text and not Path(text).exists() else (None, "", text)
        label = label or None
        path = Path(p)
        if not path.exists():
            problems.append(f"`{text}`: does not exist")
            continue
        if path.is_dir() and (path / "config.yaml").exists():
            try:
                runs.append(read_run(path, label))
            except Exception as e:  # noqa: BLE001 - report what could not be read, go on
                problems.append(f"`{text}`: {e}")
                continue
            sub = path / "evaluations"
            if sub.is_dir():
                evals.extend(read_evaluation(q) for q in sorted(sub.glob("*.json")) if is_evaluation(q))
        elif path.is_dir():
            found = [q for q in sorted(path.glob("*.json")) if is_evaluation(q)]
            if not found:
                problems.append(f"`{text}`: no run (config.yaml) and no evaluation JSON in this folder")
            evals.extend(Evaluation(q, read_evaluation(q).data, label) for q in found)
        elif is_evaluation(path):
            ev = read_evaluation(path)
            ev.label = label
            evals.append(ev)
        else:
            problems.append(f"`{text}`: neither a run folder nor an evaluation JSON")
    for ev in evals:  # name evaluations after the run whose checkpoint they used
        ck = ev.data.get("checkpoint")
        if ev.label is None and ck:
            for run in runs:
                try:
                    Path(ck).resolve().relative_to(run.dir.resolve())
                except ValueError:
                    continue
                if run.explicit_label:
                    ev.label = run.label
                break
    return runs, evals, problems


def stage_summary(stage: Stage) -> dict[str, Any]:
    return {"run": stage.run.label, "stage": stage.name, "scenario": stage.scenario, "variant": stage.variant,
            "episodes": int(stage.returns.size), "wall_s": stage.wall_s}
