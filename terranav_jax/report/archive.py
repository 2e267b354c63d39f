"""A finished row's run in small form, kept in the repository (the plan's `archive` folder).

A training folder under `runs/` holds replay buffers and optimiser states (tens of MB a stage)
and does not survive a fresh checkout; the tables are built from what a run leaves behind. So
when a row finishes at a seed, `reproduce` copies into `<archive>/<row>-s<seed>/`:

* `config.yaml` and `summary.json` of the run;
* every stage's (and restart's) files, not its folders of parameters or TensorBoard events:
  `done.json`, `eval_final.json`, `best.json` and the CSV logs (`episodes.csv`, `iterations.csv`, `evals.csv`), which give the
  training curves, convergence entries and wall times of results.json;
* the parameters alone (`train.export`'s params-only checkpoint, about a megabyte) of each stage
  that another row of the plan loads (`{curriculum}/stage1_pose`, ...), so that a later seed or
  session can train those rows on a fresh checkout;

and its evaluation JSONs (with their .npz sidecars) into `<archive>/evaluations/`. The plan
reads a training folder when it exists and the archived run otherwise (`Plan.run_dir`,
`plan.evaluation_path`). An archived run cannot resume training; its evaluated stages can be
evaluated again only where their parameters were kept.

The archive is written beside its place and renamed into it, so it is whole or absent.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from terranav_jax.report.plan import Plan, PlanError, Row, evaluated_stage, evaluation_name, row_config

LOADED = re.compile(r"\{([A-Za-z0-9_]+)\}/([A-Za-z0-9_]+)")  # '{row}/<stage>' in an override


def loaded_stages(plan: Plan, row: str) -> set[str]:
    """The stages of `row` that another row of the plan loads (`{row}/<stage>` in its overrides)."""
    return {stage for r in plan.every_row or plan.rows for o in r.overrides for name, stage in LOADED.findall(o) if name == row}


def _copy_logs(source: Path, target: Path) -> None:
    """The files of a stage folder and of its restarts' folders (`restart_<r>/`); not its
    checkpoints, select_best's `best/` parameters or TensorBoard's `tb/` (each about a MB)."""
    for item in sorted(source.iterdir()):
        if item.is_dir():
            if item.name.startswith("restart_"):
                _copy_logs(item, target / item.name)
        elif item.is_file():
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy2(item, target / item.name)


def archive_row(plan: Plan, row: Row, seed: int) -> Path | None:
    """Archives the finished run of `row` at `seed` and its evaluations; returns the archived
    folder (None for a policy row: it has no run). An archive that exists is kept, after its
    config is checked against the run's."""
    from terranav_jax.train.export import export_params
    from terranav_jax.train.rundir import read_config

    for result in row.results:
        stage = evaluated_stage(row_config(plan, row, seed), result) if row.learned else row.policy
        for scene in result.scenes:
            name = evaluation_name(plan, row, result, stage, seed, scene)
            json_path = plan.out / "evaluations" / name
            for src in (json_path, json_path.with_suffix(".npz")):
                dst = plan.archive / "evaluations" / src.relative_to(plan.out / "evaluations")
                if src.exists() and not dst.exists():
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    tmp = dst.with_name(dst.name + ".partial")
                    shutil.copy2(src, tmp)
                    tmp.rename(dst)
    if not row.learned:
        return None
    live, kept = plan.live_dir(row.name, seed), plan.archived_dir(row.name, seed)
    if (kept / "config.yaml").exists():
        if (live / "config.yaml").exists() and read_config(live) != read_config(kept):
            raise PlanError(f"{kept}: archived from another config than {live}'s; remove one of them")
        return kept
    cfg = row_config(plan, row, seed)
    tmp = kept.with_name(kept.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in ("config.yaml", "summary.json"):
        if (live / name).exists():
            shutil.copy2(live / name, tmp / name)
    for st in cfg.stages:
        _copy_logs(live / st.name, tmp / st.name)
    for stage in sorted(loaded_stages(plan, row.name)):
        export_params(live / stage, tmp / stage)
    tmp.rename(kept)
    return kept
