"""The report's generalisation section: trained networks on the held-out scenes
(configs/scenarios/heldout_*.yaml, never trained on) beside the test scenes (a)-(e).

One row per evaluated network checkpoint (its variant and stage), `fixed_seed` evaluations
only, so every row meets the same worlds. A failure that ends stuck (no progress toward the
goal over the stuck window, terranav_jax.rollout) is counted apart from one that was slow.
"""

from __future__ import annotations

from terranav_jax import metrics as M
from terranav_jax.report import tables as T
from terranav_jax.report.runs import Evaluation

COLUMNS = {"success_rate": "success", "collision_rate": "collision", "overturn_rate": "overturn",
           "timeout_rate": "timeout", "out_of_bounds_rate": "out of bounds", "stuck_rate": "stuck at the end",
           "timeout_stuck_rate": "timeouts stuck"}


def _who(ev: Evaluation) -> str:
    title = T.NETWORK_TITLES.get(ev.variant, ev.variant)
    where = "/".join(str(x) for x in (ev.data.get("run_name"), ev.data.get("stage")) if x)
    return f"{title} (`{where}`)" if where else title


def _pooled(per_scene: dict[str, Evaluation]) -> dict:
    records = {}
    for ev in per_scene.values():
        for k in M.RECORD_FIELDS:
            records.setdefault(k, []).extend(ev.data["records"].get(k, [0] * ev.metrics["episodes"]))
    dt = next(iter(per_scene.values())).data.get("control_dt", 0.1)
    return M.episode_metrics(records, control_dt=dt)


def section_generalisation(evals: list[Evaluation], bar: float = 0.85) -> str:
    heldout = T.heldout_scenes()
    groups: dict[str, dict[str, Evaluation]] = {}
    for ev in evals:
        if ev.protocol == "fixed_seed" and (ev.scenario in heldout or ev.scenario in T.TEST_SCENES):
            groups.setdefault(_who(ev), {}).setdefault(ev.scenario, ev)
    groups = {k: v for k, v in groups.items() if any(s in heldout for s in v)}
    if not groups:
        return "_No evaluation on the held-out scenes yet (`python -m terranav_jax.report RUN --evaluate`)._"
    header = ["Network", "(a)-(e) pooled"] + [f"`{s}`" for s in heldout] + ["held-out pooled", "episodes a scene"]
    rows, per = [], []
    for who, scenes in groups.items():
        tests = {s: e for s, e in scenes.items() if s in T.TEST_SCENES}
        held = {s: e for s, e in scenes.items() if s in heldout}
        cells = [who, T.fmt(_pooled(tests)["success_rate"], 2) + f" ({len(tests)} scenes)" if tests else "no eval"]
        for s in heldout:
            m = held[s].metrics if s in held else None
            cells.append("no eval" if m is None else T.fmt(m["success_rate"], 2) + (" **below bar**" if
                                                                                   m["success_rate"] < bar else ""))
        cells += [T.fmt(_pooled(held)["success_rate"], 2),
                  ", ".join(sorted({str(e.metrics["episodes"]) for e in scenes.values()}))]
        rows.append(cells)
        for s in heldout:
            if s in held:
                m = held[s].metrics
                per.append([who, f"`{s}`"] + [T.fmt(m.get(k), 2) for k in COLUMNS] +
                           [f"{m['episodes']}, seed {held[s].data.get('seed')}"])
    lines = [T.table(header, rows), "",
             f"Success rate, 100 `fixed_seed` episodes a scene unless stated; **below bar**: under {bar:.2f} "
             "(issue 21's goal for every held-out scene). Per held-out scene:", "",
             T.table(["Network", "Scene"] + list(COLUMNS.values()) + ["episodes"], per), "",
             "The held-out scenes (each file's header says how it differs from training):", ""]
    from terranav_jax.env import load_scenario

    for s in heldout:
        lines.append(f"- `{s}`: {load_scenario(s).description}")
    return "\n".join(lines)
