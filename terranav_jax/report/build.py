"""`build_report(inputs, out_dir)`: runs and evaluations -> `REPORT.md` plus figures."""

from __future__ import annotations

import datetime as _dt
import json
import time
from pathlib import Path

import numpy as np

from terranav_jax import metrics as M
from terranav_jax.report import figures as F
from terranav_jax.report.generalisation import section_generalisation
from terranav_jax.report import tables as T
from terranav_jax.report.runs import Evaluation, Run, collect
from terranav_jax.report.sections import (section_iv, section_v, section_vi, section_vii, table_vii_stages,
                                          training_table)

FIGURES = {
    "fig4": "fig4_action_space.png",
    "fig6": "fig6_separation_reward_curves.png",
    "fig7": "fig7_image_encoder_reward_curves.png",
    "fig8": "fig8_trajectories.png",
    "video": "episode.gif",
}
VIDEO_PRIORITY = ("pose_image_point", "pose_point", "pose_image", "difenet_no_lstm", "resnet18", "resnet50", "vgg16",
                  "laser_only", "rgb_only", "pose", "straight", "random")


# ---------------------------------------------------------------- figures 8 and video
def trajectory_panels(evals: list[Evaluation], max_panels: int = 6) -> tuple[list[dict], list[str]]:
    """Fig. 8 panels: episode 0 of every evaluation that shares a scene, protocol and seed
    (hence the same world), drawn over that world."""
    groups: dict[tuple, list[Evaluation]] = {}
    for ev in evals:
        if ev.npz is None:
            continue
        key = (ev.scenario, ev.data.get("scenario_file"), ev.protocol, ev.data.get("seed"))
        groups.setdefault(key, []).append(ev)
    order = sorted(groups, key=lambda k: (k[0] not in T.TEST_SCENES, list(T.TEST_SCENES).index(k[0])
                                          if k[0] in T.TEST_SCENES else 0, k[0]))
    panels, notes = [], []
    for key in order[:max_panels]:
        base = None
        paths = []
        seen = set()
        for ev in groups[key]:
            z = ev.load_npz()
            if z is None or z["qpos"].shape[0] == 0:
                continue
            world = F.episode_world(z, 0)
            if base is None:
                base = world
            elif not (np.allclose(base["hf_z"], world["hf_z"]) and np.allclose(base["start"], world["start"])):
                notes.append(f"{ev.path.name}: episode 0's world differs from the panel's; not drawn")
                continue
            if ev.name in seen:
                continue
            seen.add(ev.name)
            n = int(z["episode_length"][0])
            paths.append({"label": T.NETWORK_TITLES.get(ev.name, ev.name), "xy": z["qpos"][0, : n + 1, :2],
                          "outcome": F.outcome_of(ev.data["records"], 0)})
        if base is None:
            continue
        scenario, _, protocol, seed = key
        title = f"{T.TEST_SCENES[scenario]}: {scenario}" if scenario in T.TEST_SCENES else scenario
        panels.append({"title": f"{title}\nepisode 0, {protocol}, seed {seed}", "world": base, "paths": paths})
    if len(order) > max_panels:
        notes.append(f"{len(order) - max_panels} more scene group(s) not drawn")
    return panels, notes


def render_video(evals: list[Evaluation], path: Path, frames: int = 40) -> tuple[dict | None, str]:
    cands = [e for e in evals if e.npz is not None]
    if not cands:
        return None, "no evaluation with a saved trajectory"

    def rank(e):
        v = e.variant
        return (e.scenario not in T.TEST_SCENES, VIDEO_PRIORITY.index(v) if v in VIDEO_PRIORITY else 99)

    ev = sorted(cands, key=rank)[0]
    z = ev.load_npz()
    kept = z["qpos"].shape[0]
    if kept == 0:
        return None, f"{ev.path.name} kept no trajectory"
    succ = [i for i in range(kept) if ev.data["records"]["success"][i]]
    i = succ[0] if succ else int(np.argmax(z["episode_length"][:kept]))
    from terranav_jax.env import make_env
    from terranav_jax.report.video import render_episode

    scenario = ev.data.get("scenario_file") or ev.scenario
    if ev.data.get("scenario_file") and not Path(scenario).exists():
        return None, f"scenario file {scenario} of {ev.path.name} is gone"
    env = make_env(scenario, ev.data.get("overrides") or None)
    info = render_episode(env, F.episode_world(z, i), z["qpos"][i], int(z["episode_length"][i]), path, frames=frames)
    outcome = F.outcome_of(ev.data["records"], i)
    return info, (f"{T.NETWORK_TITLES.get(ev.name, ev.name)} on `{ev.scenario}`, episode {i} ({outcome}, "
                  f"{int(z['episode_length'][i])} steps) from `{ev.path.name}`")


# ---------------------------------------------------------------- evaluation on demand
def run_evaluations(runs: list[Run], out_dir: Path, episodes_v: int | None = None, episodes_vii: int = 10,
                    seed: int = 0, baselines=("straight",), overrides: dict | None = None,
                    force: bool = False, episodes_heldout: int = 100, log=print) -> list[Evaluation]:
    """Evaluates every stage checkpoint (and the baselines) that a table needs; writes JSONs
    to out_dir/evaluations (skipping those already there unless `force`).

    Table V: each stage whose network is in a row, on that row's scene and protocol, under
    the stage's own reward. Table VII: each Table VII network (one stage per row, chosen by
    `table_vii_stages`; a labelled run's own networks too) and each baseline on the five
    test scenes with `fixed_seed` (so all meet the same worlds), under the full reward R with
    r_goal 1000. Generalisation: each run's final stage on the test scenes and the held-out
    scenes, `episodes_heldout` fixed_seed episodes each, under R."""
    from terranav_jax import evaluate as E
    from terranav_jax.report.runs import read_evaluation

    jobs = []  # (name, policy factory, scenario, protocol, episodes)
    for run in runs:
        for st in run.stages:
            if not st.has_checkpoint:
                continue
            for _, _, scenario, protocol, _, variant, _ in T.TABLE_V:
                if variant == st.variant:
                    n = episodes_v or T.TABLE_V_EPISODES[protocol]
                    jobs.append((f"{run.label}-{st.name}", st, scenario, protocol, n, None))
        if run.explicit_label and run.label not in T.TABLE_VII:  # a labelled run gets rows of its own
            vii = {}
            for st in run.stages:
                if st.has_checkpoint and st.variant in T.TABLE_VII:
                    if st.variant not in vii or st.scenario == T.TABLE_VII_SCENARIO:
                        vii[st.variant] = st
            for st in vii.values():
                for scene in T.TEST_SCENES:
                    jobs.append((f"{run.label}-{st.name}", st, scene, "fixed_seed", episodes_vii, "R"))
    for st in table_vii_stages(runs).values():  # one stage per Table VII row, across all runs
        for scene in T.TEST_SCENES:
            jobs.append((f"{st.run.label}-{st.name}", st, scene, "fixed_seed", episodes_vii, "R"))
    for run in runs:  # generalisation: the final model on (a)-(e) and on the held-out scenes
        st = run.final
        if st is not None and st.has_checkpoint and st.variant in T.TABLE_VII:
            for scene in list(T.TEST_SCENES) + T.heldout_scenes():
                jobs.append((f"{run.label}-{st.name}", st, scene, "fixed_seed", episodes_heldout, "R"))
    for b in baselines:
        for scene in T.TEST_SCENES:
            jobs.append((f"baseline-{b}", b, scene, "fixed_seed", episodes_vii, "R"))
    seen, out = set(), []
    (out_dir / "evaluations").mkdir(parents=True, exist_ok=True)
    policies = {}
    for name, who, scenario, protocol, n, reward in jobs:
        tag = f"{name}-{scenario}-{protocol}-n{n}-s{seed}" + (f"-{reward}" if reward else "")
        fname = out_dir / "evaluations" / (tag.replace("/", "_") + ".json")
        if fname in seen:
            continue
        seen.add(fname)
        if fname.exists() and not force:
            out.append(read_evaluation(fname))
            continue
        pkey = (who if isinstance(who, str) else str(who.dir), reward)
        if pkey not in policies:  # Table VII: every algorithm under the full reward R (comparable rewards)
            policies[pkey] = (E.baseline_policy(who, reward or "R") if isinstance(who, str) else
                              E.checkpoint_policy(who.dir, reward=reward, r_goal=1000.0 if reward else None))
        policy = policies[pkey]
        t0 = time.time()
        res = E.evaluate(scenario, policy, n, seed, protocol, overrides, max_steps=400)
        res.save(fname)
        log(f"[report] {name} on {scenario} ({protocol}, {n} episodes): success "
            f"{res.metrics['success_rate']:.2f} in {time.time() - t0:.0f} s")
        ev = read_evaluation(fname)
        if not isinstance(who, str):
            ev.label = who.run.label if who.run.explicit_label else None
        out.append(ev)
    return out


# ---------------------------------------------------------------- the report
def build_report(inputs: list[str], out_dir, window: int = M.WINDOW, evaluate: bool = False,
                 episodes_v: int | None = None, episodes_vii: int = 10, seed: int = 0, baselines=("straight",),
                 episodes_heldout: int = 100,
                 eval_overrides: dict | None = None, video: bool = True, video_frames: int = 40, log=print) -> dict:
    """Writes out_dir/REPORT.md and its figures; returns {"report": path, "figures": {...}, ...}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs, evals, problems = collect(inputs)
    if evaluate:
        evals = evals + run_evaluations(runs, out_dir, episodes_v, episodes_vii, seed, baselines, eval_overrides,
                                        episodes_heldout=episodes_heldout, log=log)
    figs = {k: out_dir / v for k, v in FIGURES.items()}

    md_iv, curves_iv = section_iv(runs, window)
    md_v = section_v(runs, evals)
    md_vi, curves_vi = section_vi(runs, window)
    md_vii, md_vii_scenes, _ = section_vii(evals)
    md_gen = section_generalisation(evals)

    F.plot_action_space(figs["fig4"])
    F.plot_reward_curves(curves_iv, figs["fig6"], "Fig. 6: reward curves, non-separated vs separated training "
                         "(final stage, rugged_obstacle)", window,
                         empty_message="no run for Table IV (needs a curriculum run and/or a non-separated run)")
    F.plot_reward_curves(curves_vi, figs["fig7"], "Fig. 7: image encoders on flat_obstacle", window, span=M.SPAN,
                         empty_message="no run for Table VI (image-encoder runs on flat_obstacle)")
    panels, traj_notes = trajectory_panels(evals)
    F.plot_trajectories(panels, figs["fig8"], "Fig. 8: top-down trajectories over the terrain height map")
    video_info, video_note = (None, "video disabled (--no-video)")
    if video:
        try:
            video_info, video_note = render_video(evals, figs["video"], video_frames)
        except Exception as e:  # noqa: BLE001 - a missing GL backend must not lose the report
            video_info, video_note = None, f"rendering failed: {type(e).__name__}: {e}"

    lines = ["# terranav_jax reproduction report",
             "",
             f"Generated {_dt.datetime.now().isoformat(timespec='seconds')} by "
             f"`python -m terranav_jax.report {' '.join(inputs)}`.",
             "Seed paper: DifeNet (IV-B to IV-D). Cells read **ours / paper**; `no run` means no run or "
             "evaluation for that row was given.",
             ""]
    lines += ["## Inputs", ""]
    for r in runs:
        lines.append(f"- run `{r.label}` ({r.dir}): " + ", ".join(
            f"`{s.name}` ({s.variant} on {s.scenario}, {s.returns.size} episodes"
            + (f", {s.wall_s / 60:.1f} min" if s.wall_s else "") + ")" for s in r.stages))
    for ev in evals:
        m = ev.metrics
        lines.append(f"- evaluation `{ev.path.name}`: {T.NETWORK_TITLES.get(ev.variant, ev.variant)} on "
                     f"`{ev.scenario}`, {m['episodes']} episodes, `{ev.protocol}`, seed {ev.data.get('seed')}, "
                     f"{ev.data.get('wall_s', '?')} s")
    if not runs and not evals:
        lines.append("- nothing (every table below says `no run`)")
    if runs:
        lines += ["", "Training stages (smoothed-curve statistics as in Table VI, over each stage's own episodes):", "",
                  training_table(runs, window)]
    for p in problems:
        lines.append(f"- could not read {p}")
    lines += ["", "## Table IV: training comparison (rugged_obstacle)", "", md_iv, "",
              "Convergence time: wall-clock training time to the convergence episode of the final stage (plus "
              "every earlier stage's wall time for the curriculum). Convergence value: mean raw return from "
              "that episode to the end. See *Definitions*.", "",
              f"![Fig. 6]({FIGURES['fig6']})", "",
              "## Table V: modal separation ablation (success rate)", "", md_v, "",
              "## Table VI: training progress on flat_obstacle (episodes 0-600)", "", md_vi, "",
              f"![Fig. 7]({FIGURES['fig7']})", "",
              "## Table VII: test scenes (a)-(e), pooled over the scenes", "", md_vii, "",
              "Per scene (ours):", "", md_vii_scenes, "",
              "## Generalisation: held-out scenes", "", md_gen, "",
              "## Fig. 4: lattice action space", "", f"![Fig. 4]({FIGURES['fig4']})", "",
              "## Fig. 8: trajectories", "",
              "Episode 0 of every policy evaluated on a scene with the same protocol and seed (hence the same "
              "world), over the terrain height map: features (slopes, boulders, pits, ponds) as outlines, "
              "solid obstacles filled, start and goal marked.", "",
              f"![Fig. 8]({FIGURES['fig8']})", ""]
    for n in traj_notes:
        lines.append(f"- {n}")
    lines += ["", "## Video", ""]
    if video_info:
        lines += [f"![episode]({FIGURES['video']})", "",
                  f"{video_note}: {video_info['frames']} frames at {video_info['size'][0]}x{video_info['size'][1]}, "
                  f"MuJoCo `Renderer` from `UGVEnv.to_mujoco`, chase camera."]
    else:
        lines.append(f"No video: {video_note}.")
    lines += ["", "## Definitions", "",
              "- **Metrics** (`terranav_jax.metrics.episode_metrics`): success / overturn / collision rate = "
              "fraction of episodes ending that way; average speed = mean over episodes of path length / "
              "(steps x control period); average distance in successful episodes = mean path length of the "
              "successful ones; single-step reward = total reward / total steps; average episode reward = mean "
              "return.",
              f"- **Curves**: per-episode training returns in order of completion, smoothed by a {window}-episode "
              "trailing mean. Table VI's min / max / start / end / Δ are over episodes 0-600 of the smoothed curve.",
              f"- **Convergence**: L = mean of the smoothed curve over its last {int(M.TAIL * 100)}% of episodes; "
              f"band = {M.TOL:g} x (max - min of the smoothed curve), or {M.NOISE_Z:g} standard errors of a "
              "window's mean where wider (the spread of the final returns about their straight line, over "
              "√window). The convergence episode is the first from which the smoothed curve stays within L ± "
              "band to the end; the convergence value is the mean raw return from there on. A curve that leaves "
              "the band inside its final window, or whose final returns' straight line moves by more than the "
              "band (still rising or falling at the end), has not converged.",
              "- **Protocols** (`python -m terranav_jax.evaluate --protocol`): `random` (independent random "
              "worlds and starts), `fixed_seed` (the same seeded episodes for every network), `centreline` "
              "(10 starts on parallel centreline lanes of one terrain, episode i on lane i mod 10). Table VII uses "
              "`fixed_seed`, so all algorithms meet the same worlds.",
              ""]
    report = out_dir / "REPORT.md"
    report.write_text("\n".join(lines))
    summary = {"report": str(report),
               "figures": {k: str(v) for k, v in figs.items() if v.exists() and (k != "video" or video_info)},
               "runs": [r.label for r in runs], "evaluations": [str(e.path) for e in evals], "problems": problems,
               "video": video_info, "video_note": video_note}
    (out_dir / "report.json").write_text(json.dumps(summary, indent=1))
    return summary
