"""results.json and RESULTS.md: every row of the plan, its seeds pooled into a mean and a spread.

One entry per (table, algorithm) of the plan (`report/plan.py`), from whatever has finished:

* `table`, `algorithm`, `title`, `learned`, `row` (the plan row that trains it), `stage`,
  `control_dt` (seconds between the evaluated policy's actions);
* `env_steps` (the budget behind it: num_envs x iterations x restarts, summed over a run when
  its reference is a whole run) and `reference_env_steps` (its reference's, or null);
* `seeds` (those with every scene evaluated), `planned_seeds`, `complete`;
* `episodes_per_scene`, `scenes`, `protocol` (fixed_seed; Table V's rows their own), `eval_seed`;
* each of the seven IV-B-2 metrics (`metrics.METRIC_KEYS`) as {mean, std, per_seed}: a seed's
  value pools its episodes over the scenes; std is over seeds (ddof 1; 0 with one seed);
* for learned rows (Table V's aside) the training curve of the evaluated stage (`convergence_episode`,
  `convergence_value`, `curve_start`, `curve_end`: `metrics.training_progress`), Table IV's
  `convergence_hours` (`sections.convergence_hours`: earlier stages' wall time + the final
  stage's to convergence) and `train_wall_s` (the run's stages' wall time), each as
  {mean, std, per_seed} over the seeds whose value exists.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from terranav_jax import metrics as M
from terranav_jax.report import tables as T
from terranav_jax.report.plan import (TABLES, Plan, evaluated_stage, evaluation_path, result_budgets,
                                      result_control_dt, row_config, run_state)

TRAINING_KEYS = ("convergence_episode", "convergence_value", "curve_start", "curve_end", "convergence_hours",
                 "train_wall_s")


def spread(values) -> dict:
    """{mean, std (over seeds, ddof 1; 0 for one), per_seed} of the values that exist."""
    vals = [None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v) for v in values]
    have = np.asarray([v for v in vals if v is not None], np.float64)
    if have.size == 0:
        return {"mean": None, "std": None, "per_seed": vals}
    std = float(have.std(ddof=1)) if have.size > 1 else 0.0
    return {"mean": float(have.mean()), "std": std, "per_seed": vals}


def _pooled_metrics(paths: list[Path]) -> dict:
    records, dt = {}, 0.1
    for path in paths:
        data = json.loads(path.read_text())
        n = data["metrics"]["episodes"]
        for k in M.RECORD_FIELDS:
            records.setdefault(k, []).extend(data["records"].get(k, [0] * n))
        dt = data.get("control_dt", dt)
    return M.episode_metrics(records, control_dt=dt)


def _training(run_dir: Path, stage: str) -> dict:
    from terranav_jax.report.runs import read_run
    from terranav_jax.report.sections import convergence_hours

    run = read_run(run_dir)
    st = next((s for s in run.stages if s.name == stage), None)
    out = dict.fromkeys(TRAINING_KEYS)
    if st is None:
        return out
    prog = M.training_progress(st.returns)
    out.update(convergence_episode=prog["convergence_episode"], convergence_value=prog["convergence_value"],
               curve_start=prog["start"], curve_end=prog["end"])
    if st is run.final:
        out["convergence_hours"] = convergence_hours(run, M.WINDOW)[0]
    walls = [s.wall_s for s in run.stages]
    out["train_wall_s"] = float(sum(walls)) if all(w is not None for w in walls) else None
    return out


def collect_results(plan: Plan) -> list[dict]:
    rows = []
    for row in plan.every_row or plan.rows:  # the whole plan's, also when --rows narrowed what trains
        for result in row.results:
            seeds, per_seed, training = [], [], []
            # a policy without training does not depend on the seed: one evaluation
            for seed in (plan.planned_seeds if row.learned else plan.planned_seeds[:1]):
                if run_state(plan, row, seed) != "done":
                    continue
                stage = evaluated_stage(row_config(plan, row, seed), result) if row.learned else row.policy
                paths = [evaluation_path(plan, row, result, stage, seed, s) for s in result.scenes]
                if not all(p.exists() for p in paths):
                    continue
                seeds.append(seed)
                per_seed.append(_pooled_metrics(paths))
                if row.learned and result.table != "V":  # Table V has no training columns
                    training.append(_training(plan.run_dir(row.name, seed), stage))
            own, ref = result_budgets(plan, row, result, plan.seeds[0])
            stage = evaluated_stage(row_config(plan, row, plan.seeds[0]), result) if row.learned else None
            entry = {
                "table": result.table, "algorithm": result.algorithm, "title": TABLES[result.table][result.algorithm][0],
                "learned": row.learned, "row": row.name, "stage": stage, "note": result.note,
                "control_dt": result_control_dt(plan, row, result),
                "env_steps": own, "reference": result.reference, "reference_env_steps": ref,
                "seeds": seeds, "planned_seeds": list(plan.planned_seeds if row.learned else plan.planned_seeds[:1]),
                "episodes_per_scene": plan.episodes(result), "scenes": list(result.scenes),
                "protocol": result.protocol, "eval_seed": plan.eval_seed,
            }
            entry["complete"] = entry["seeds"] == entry["planned_seeds"]
            for k in M.METRIC_KEYS:
                entry[k] = spread([m.get(k) for m in per_seed])
            if row.learned and result.table != "V":
                for k in TRAINING_KEYS:
                    entry[k] = spread([t[k] for t in training])
            rows.append(entry)
    return rows


def _ms(d: dict | None, digits: int, missing: str = "—") -> str:
    """mean ± std of the seeds that have a value; where some seeds have none (a training curve
    without a plateau), how many of them the cell stands for and what the others read."""
    if not d or d.get("mean") is None:
        return missing
    n, total = sum(v is not None for v in d["per_seed"]), len(d["per_seed"])
    cell = f"{d['mean']:.{digits}f} ± {d['std']:.{digits}f}" if n > 1 else f"{d['mean']:.{digits}f}"
    others = missing if missing != "—" else "without a value"
    return cell if n == total else f"{cell} ({n} of {total} seeds; {total - n} {others})"


def _who(e: dict) -> str:
    done = f"{len(e['seeds'])}/{len(e['planned_seeds'])} seeds" if e["learned"] else "no training"
    budget = "" if not e["learned"] else f"; {e['env_steps']:,} env steps" + (
        f" (reference {e['reference']}: {e['reference_env_steps']:,})" if e["reference_env_steps"] else "")
    period = f"; acts every {e['control_dt']:g} s" if e.get("control_dt") is not None else ""
    return f"`{e['row']}`: {done}{budget}{period}" + (f"; {e['note']}" if e.get("note") else "")


def markdown(plan: Plan, results: list[dict]) -> str:
    out = ["# Seeded results: Tables IV-VII\n",
           f"Built by `python -m terranav_jax.report.reproduce --plan {plan.path}` from `results.json` "
           f"(run folders under `{plan.out}`). Each cell is mean ± std over the seeds listed (std over seeds, "
           f"ddof 1); a seed pools its {plan.episodes_per_scene} fixed-seed episodes per scene over the "
           f"scenes named (evaluation seed {plan.eval_seed}, reward R, r_goal 1000: every row meets the same "
           f"worlds; Table V: the paper's protocol and episodes of each row, named in it). Paper values after "
           f"the slash. A row with fewer seeds than planned is unfinished.\n"]
    metric_digits = T.METRIC_DIGITS
    for table in ("VII", "VI", "IV", "V"):
        entries = [e for e in results if e["table"] == table]
        if not entries:
            continue
        rows = []
        for e in entries:
            never = "not converged" if e["seeds"] else "—"  # metrics.convergence found no plateau
            entry = TABLES[table][e["algorithm"]]  # Table IV: (title, hours, value); VI, VII: (title, numbers)
            paper = entry[1:] if table == "IV" else (entry[1] or (None,) * 7)
            if table == "VII":
                cells = [f"{_ms(e[k], metric_digits[k])} / {T.fmt(paper[i], metric_digits[k]) if paper[i] is not None else '—'}"
                         for i, k in enumerate(M.METRIC_KEYS)]
            elif table == "V":
                v = entry[1]
                rows.append([v.modality, f"{v.scene_title} (`{v.scenario}`)",
                             f"{e['episodes_per_scene']} episodes, `{e['protocol']}`", T.VARIANT_TITLES[v.variant],
                             f"{_ms(e['success_rate'], 2)} / {v.paper:.2f}", _who(e)])
                continue
            elif table == "VI":
                cells = [_ms(e["success_rate"], 2),
                         f"{_ms(e.get('convergence_episode'), 0, never)} / {paper[5]}",
                         f"{_ms(e.get('convergence_value'), 1, never)} / {paper[6]}"]
            else:
                cells = [_ms(e["success_rate"], 2),
                         f"{_ms(e.get('convergence_hours'), 3, never)} / {paper[0]}",
                         f"{_ms(e.get('convergence_value'), 1, never)} / {paper[1]}"]
            rows.append([e["title"]] + cells + [_who(e)])
        if table == "VII":
            header = ["Algorithm"] + list(M.METRIC_KEYS.values()) + ["runs"]
            title = "Table VII: perception, the five test scenes (a)-(e)"
        elif table == "VI":
            header = ["Algorithm", "Success Rate", "Convergence Episodes", "Convergence Value", "runs"]
            title = "Table VI: image encoders (success on the scenes named in results.json; training curves)"
        elif table == "V":
            header = ["Evaluated Modality", "Scenario", "Experimental Setup", "Evaluated Network", "Success Rate", "runs"]
            title = "Table V: modal separation ablation (each stage of the curriculum, and the pose stage before it)"
        else:
            header = ["Algorithm", "Success Rate", "Convergence Time (h)", "Convergence Value", "runs"]
            title = "Table IV: modality separation"
        out += [f"## {title}\n", T.table(header, rows), ""]
    return "\n".join(out) + "\n"


FIGURES = {"IV": ("fig6_separation.png", "Fig. 6: training reward, separated vs non-separated"),
           "VI": ("fig7_image_encoders.png", "Fig. 7: training reward of the image encoders (flat_obstacle)"),
           "VII": ("fig8_trajectories.png", "Fig. 8: episode 0 of each Table VII row on the test scenes")}


def write_figures(plan: Plan, results: list[dict], folder: Path) -> dict[str, Path]:
    """Figs. 6-8 from the same runs and evaluations as the tables: the training reward of the
    evaluated stage of every Table IV / VI row and seed, and the first seed's trajectories on
    each Table VII scene (every row meets the same worlds, so each panel overlays the rows). A
    table without rows in the plan gets no figure, and one left by an earlier build is removed
    (a row without finished seeds: a placeholder)."""
    from terranav_jax.report import figures as F
    from terranav_jax.report.build import trajectory_panels
    from terranav_jax.report.runs import read_evaluation, read_run

    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    planned = {x["table"] for x in results}
    for table in set(FIGURES) - planned:
        (folder / FIGURES[table][0]).unlink(missing_ok=True)
    for table in ("IV", "VI"):
        if table not in planned:
            continue
        curves = []
        for e in (x for x in results if x["table"] == table and x["learned"]):
            for seed in e["seeds"]:
                run = read_run(plan.run_dir(e["row"], seed))
                st = next(s for s in run.stages if s.name == e["stage"])
                curves.append((f"{e['title']} (seed {seed})", st.returns))
        name, title = FIGURES[table]
        out[table] = F.plot_reward_curves(curves, folder / name, title)
    evals = []
    for e in (x for x in results if x["table"] == "VII" and x["seeds"]):
        row = plan.row(e["row"])
        for scene in e["scenes"]:
            result = next(r for r in row.results if r.table == "VII" and r.algorithm == e["algorithm"])
            ev = read_evaluation(evaluation_path(plan, row, result, e["stage"] or row.policy, e["seeds"][0], scene))
            ev.label = e["title"]  # a path per table row (two rows may share a network)
            evals.append(ev)
    if "VII" in planned:
        panels, _ = trajectory_panels(evals)
        name, title = FIGURES["VII"]
        out["VII"] = F.plot_trajectories(panels, folder / name, title)
    return out


def write_results(plan: Plan) -> dict:
    from terranav_jax.train import files

    results = collect_results(plan)
    plan.report.mkdir(parents=True, exist_ok=True)
    json_path, md_path = plan.report / "results.json", plan.report / "RESULTS.md"
    files.write_json(json_path, {"plan": str(plan.path), "rows": results})
    figures = write_figures(plan, results, plan.report / "results_figures")
    md = markdown(plan, results) + "\n".join(
        f"![{FIGURES[t][1]}](results_figures/{FIGURES[t][0]})\n" for t in ("IV", "VI", "VII") if t in figures)
    files.write_text(md_path, md)
    return {"json": json_path, "markdown": md_path, "rows": len(results), "figures": figures}
