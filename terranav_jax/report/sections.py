"""The report's tables: which run or evaluation fills each row of Tables IV-VII, and the rows.

Rows are matched from each run's config (a `label:` first, then the curriculum's shape or a
run name from `terranav_jax.report.tables`); each `section_*` returns its Markdown table (and
the reward curves its figure draws).
"""

from __future__ import annotations

from terranav_jax import metrics as M
from terranav_jax.report import tables as T
from terranav_jax.report.runs import Evaluation, Run, Stage


# ---------------------------------------------------------------- choosing rows
def find_separated(runs: list[Run]) -> tuple[Run | None, str]:
    for r in runs:
        if r.label in ("separated", "modality_separation"):
            return r, "labelled"
    for r in runs:
        if len(r.stages) >= 2 and r.final.freeze:
            return r, "curriculum: several stages, the last with frozen modules"
    return None, ""


def find_non_separated(runs: list[Run]) -> tuple[Run | None, str]:
    for r in runs:
        if r.label in T.NON_SEPARATED_RUNS:
            return r, "labelled"
    for r in runs:
        if r.name in T.NON_SEPARATED_RUNS and r.final is not None and not r.final.freeze:
            return r, f"run name `{r.name}`"
    for r in runs:
        f = r.final
        if f is not None and len(r.stages) == 1 and not f.freeze and {"image", "point"} <= set(f.modalities):
            return r, "one stage, every module trained at once"
    return None, ""


def curve_stats(stage: Stage, window: int) -> dict:
    return M.training_progress(stage.returns, window=window)


def convergence_hours(run: Run, window: int) -> tuple[float | None, str]:
    """Wall time to convergence of the run's final stage, plus every earlier stage's time."""
    f = run.final
    if f is None or f.returns.size == 0:
        return None, "no episodes logged"
    if f.log_iterations.size == 0:
        return None, "no wall_s in iterations.csv"
    t = M.convergence_time_s(f.episode_iterations, f.returns, f.log_iterations, f.log_wall_s, window)
    if t is None:
        return None, "not converged"
    before = sum(s.wall_s or 0.0 for s in run.stages[:-1])
    note = f"{len(run.stages) - 1} earlier stage(s) {before / 3600:.3f} h + final stage {t / 3600:.3f} h" \
        if len(run.stages) > 1 else ""
    return (before + t) / 3600.0, note


def eval_index(evals: list[Evaluation]):
    idx = {}
    for ev in evals:
        idx.setdefault((ev.variant, ev.scenario, ev.protocol), []).append(ev)
    return idx


# ---------------------------------------------------------------- sections
def training_table(runs: list[Run], window: int) -> str:
    rows = []
    for r in runs:
        for st in r.stages:
            s = curve_stats(st, window) if st.returns.size else None
            ev = st.eval_final or {}
            rows.append([f"`{r.label}`", f"`{st.name}`", T.NETWORK_TITLES.get(st.variant, st.variant), st.scenario,
                         str(st.returns.size),
                         "n/a" if not s else f"{s['start']:.1f} → {s['end']:.1f}",
                         "n/a" if not s or s["convergence_episode"] is None else
                         f"{s['convergence_episode']} / {s['convergence_value']:.1f}",
                         "n/a" if st.wall_s is None else f"{st.wall_s / 60:.1f}",
                         T.pct(ev.get("success_rate")) + (f" ({ev.get('episodes')} ep.)" if ev else "") if ev else "n/a",
                         "last" if not st.selected else
                         f"{st.selected['iteration']} (val {T.pct(st.selected.get('success_rate'))})"])
    return T.table(["run", "stage", "network", "scene", "episodes", "start → end (0-600)",
                    "convergence episode / value", "wall (min)", "trainer's greedy eval success (test episodes)",
                    "parameters of iteration (select_best)"], rows)



def section_iv(runs, window) -> tuple[str, list]:
    rows, curves = [], []
    for key, finder in (("non_separated", find_non_separated), ("separated", find_separated)):
        title, p_time, p_value = T.TABLE_IV[key]
        run, why = finder(runs)
        if run is None or run.final.returns.size == 0:
            rows.append([title, T.pair("no run", f"{p_time} h"), T.pair("no run", f"{p_value}"), "—"])
            continue
        hours, note = convergence_hours(run, window)
        conv = M.convergence(run.final.returns, window)
        time_cell = T.pair("not converged" if hours is None else f"{hours:.3f} h", f"{p_time} h")
        value_cell = T.pair("not converged" if conv["value"] is None else f"{conv['value']:.1f}", f"{p_value}")
        src = f"`{run.label}` ({why}); final stage `{run.final.name}` on `{run.final.scenario}`, " \
              f"{run.final.returns.size} episodes" + (f"; {note}" if note else "")
        rows.append([title, time_cell, value_cell, src])
        curves.append((f"{title} [{run.label}]", run.final.returns))
    md = T.table(["Training Method/Metric", "Convergence Time (ours / paper)", "Convergence Value (ours / paper)",
                  "our run"], rows)
    return md, curves


def _v_rank(ev: Evaluation) -> int:
    """Table V is the modal-separation ablation: a labelled evaluation first, then the
    curriculum's stages, then the baseline runs (configs/baselines) of the same network."""
    if ev.label is not None:
        return 0
    baselines = set(T.TABLE_VI_RUNS.values()) | set(T.TABLE_VII_RUNS.values()) | set(T.NON_SEPARATED_RUNS)
    return 2 if ev.data.get("run_name") in baselines else 1


def section_v(runs, evals) -> str:
    idx = {k: sorted(v, key=_v_rank) for k, v in eval_index(evals).items()}  # stable: input order within a rank
    rows = []
    for modality, scene, scenario, protocol, setup, variant, paper in T.TABLE_V:
        cands = idx.get((variant, scenario, protocol), [])
        source = ""
        if cands:
            ev = cands[0]
            ours = T.pct(ev.metrics["success_rate"])
            source = f"`{ev.path.name}`: {ev.metrics['episodes']} episodes, `{protocol}`, seed {ev.data.get('seed')}"
        else:
            other = sorted((e for (v, s, _), es in idx.items() if v == variant and s == scenario for e in es),
                           key=_v_rank)
            stage = next((st for r in runs for st in r.stages if st.variant == variant and st.scenario == scenario
                          and st.eval_final), None)
            if other:
                ev = other[0]
                ours = T.pct(ev.metrics["success_rate"]) + "*"
                source = f"*protocol `{ev.protocol}` instead of `{protocol}`: `{ev.path.name}`"
            elif stage is not None:
                ours = T.pct(stage.eval_final.get("success_rate")) + "†"
                source = f"†trainer's final greedy eval of `{stage.label}` ({stage.eval_final.get('episodes')} episodes)"
            else:
                ours = "no run"
                source = "—"
        rows.append([modality, f"{scene} (`{scenario}`)", f"{setup} (`{protocol}`)", T.NETWORK_TITLES[variant],
                     T.pair(ours, T.pct(paper)), source])
    return T.table(["Evaluated Modality", "Scenario", "Experimental Setup", "Evaluated Network",
                    "Navigation Success Rate (ours / paper)", "our source"], rows)


def table_vi_stages(runs) -> dict[str, Stage]:
    out = {}
    for key in T.TABLE_VI:
        for r in runs:  # a labelled run first
            if r.label == key and r.final is not None:
                out[key] = r.final
                break
        if key in out:
            continue
        for r in runs:  # then the baseline run of configs/baselines/ (the rows' shared budget)
            st = next((s for s in r.stages if r.name == T.TABLE_VI_RUNS.get(key) and s.variant == key
                       and s.returns.size), None)
            if st is not None:
                out[key] = st
                break
        if key in out:
            continue
        for r in runs:
            st = next((s for s in r.stages if s.variant == key and s.scenario == T.TABLE_VI_SCENARIO
                       and s.returns.size), None)
            if st is not None:
                out[key] = st
                break
    return out


def section_vi(runs, window) -> tuple[str, list]:
    chosen = table_vi_stages(runs)
    rows, curves = [], []
    for key, (title, paper) in T.TABLE_VI.items():
        st = chosen.get(key)
        if st is None:
            rows.append([title] + [T.pair("no run", T.fmt(p, 1) if i < 5 else str(p)) for i, p in enumerate(paper)]
                        + ["—"])
            continue
        s = curve_stats(st, window)
        cells = []
        for i, k in enumerate(T.TABLE_VI_KEYS):
            v = s[k]
            ours = "n/a" if v is None else (str(v) if k == "convergence_episode" else f"{v:.1f}")
            if k == "delta" and v is not None:
                ours = ("↑ " if v >= 0 else "↓ ") + f"{abs(v):.1f}"
            p = paper[i]
            ptxt = f"↑ {p}" if k == "delta" else str(p)
            cells.append(T.pair(ours, ptxt))
        note = f"`{st.label}`: {s['episodes']} episodes" + ("" if s["span_complete"] else
                                                             f" (span has only {s['span_episodes']} episodes)")
        rows.append([title] + cells + [note])
        curves.append((title, st.returns))
    md = T.table(["Algorithm", "Min", "Max", "Start Value", "End Value", "Δ Value", "Convergence Episodes",
                  "Convergence Metrics", "our run"], rows)
    return md, curves


def table_vii_stages(runs) -> dict[str, Stage]:
    """The checkpointed stage each Table VII row evaluates: a run labelled with the row's key,
    else the row's baseline run (configs/baselines/<key>.yaml), else a stage of that network
    trained on rugged_obstacle, else any stage of that network (first run given first)."""
    out = {}
    for key in T.TABLE_VII:
        cands = []
        for r in runs:
            for st in r.stages:
                if not st.has_checkpoint:
                    continue
                if r.explicit_label and r.label == key and (st.variant == key or st is r.final):
                    rank = 0
                elif st.variant != key:
                    continue
                elif r.name == T.TABLE_VII_RUNS[key]:
                    rank = 1
                elif st.scenario == T.TABLE_VII_SCENARIO:
                    rank = 2
                else:
                    rank = 3
                cands.append((rank, len(cands), st))
        if cands:
            out[key] = min(cands, key=lambda c: c[:2])[2]
    return out


def _vii_rank(ev: Evaluation) -> int:
    """Which evaluation of a network fills its Table VII row when several exist (lowest first)."""
    if ev.label is not None:
        return 0
    if ev.data.get("run_name") is not None and ev.data.get("run_name") == T.TABLE_VII_RUNS.get(ev.name):
        return 1
    if ev.data.get("train_scenario") == T.TABLE_VII_SCENARIO:
        return 2
    return 3


def section_vii(evals) -> tuple[str, str, list]:
    scene_evals = sorted((e for e in evals if e.scenario in T.TEST_SCENES), key=_vii_rank)  # stable
    groups: dict[str, dict[str, Evaluation]] = {}
    for ev in scene_evals:
        groups.setdefault(ev.name, {}).setdefault(ev.scenario, ev)
    rows = []
    pooled = {}
    for name, per_scene in groups.items():
        records = {}
        for ev in per_scene.values():
            for k in M.RECORD_FIELDS:
                records.setdefault(k, []).extend(ev.data["records"].get(k, [0] * ev.metrics["episodes"]))
        dt = next(iter(per_scene.values())).data.get("control_dt", 0.1)
        pooled[name] = (M.episode_metrics(records, control_dt=dt), per_scene)
    for key, (title, paper) in T.TABLE_VII.items():
        if key in pooled:
            m, per_scene = pooled[key]
            scenes = ", ".join(sorted(T.TEST_SCENES[s].split()[0] for s in per_scene))
            rows.append([title] + T.metric_cells(m, paper) + [f"{m['episodes']} over {scenes}"])
        else:
            rows.append([title] + T.metric_cells(None, paper, missing="no run") + ["—"])
    for name, (m, per_scene) in pooled.items():
        if name in T.TABLE_VII:
            continue
        scenes = ", ".join(sorted(T.TEST_SCENES[s].split()[0] for s in per_scene))
        rows.append([T.NETWORK_TITLES.get(name, name) + " (not in the paper)"] + T.metric_cells(m, None)
                    + [f"{m['episodes']} over {scenes}"])
    header = ["Algorithm"] + [f"{t} (ours / paper)" for t in M.METRIC_KEYS.values()] + ["our episodes (scenes)"]
    main = T.table(header, rows)
    # per-scene breakdown (ours only; the paper gives none)
    prow = []
    for name, (_, per_scene) in pooled.items():
        for scene, title in T.TEST_SCENES.items():
            ev = per_scene.get(scene)
            if ev is None:
                continue
            m = ev.metrics
            prow.append([T.NETWORK_TITLES.get(name, name), title] +
                        [T.fmt(m.get(k), T.METRIC_DIGITS[k]) for k in M.METRIC_KEYS] +
                        [f"{m['episodes']}, `{ev.protocol}`, seed {ev.data.get('seed')}"])
    per = T.table(["Algorithm", "Scene"] + list(M.METRIC_KEYS.values()) + ["episodes"], prow) if prow else \
        "_No evaluation on the test scenes (a)-(e) yet._"
    return main, per, scene_evals
