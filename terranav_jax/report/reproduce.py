"""python -m terranav_jax.report.reproduce: train every row of the plan over its seeds, evaluate
them, and write `results.json` and `RESULTS.md` (Tables IV-VII with their spread).

    python -m terranav_jax.report.reproduce [--plan configs/reproduce.yaml] [--seeds 0,1,2]
        [--rows pose_point,...] [--episodes N] [--no-train] [--dry-run]

It is resumable and skips finished work: a row's run folder `<out>/<row>-s<seed>/` whose every
stage has its done.json is not trained again, an unfinished one continues from its checkpoints
(`train.run.run` on that folder), and an evaluation whose JSON exists is read, not rerun. A
finished row is archived in small form (`report/archive.py`: logs, evaluations and the
parameters other rows load) into the plan's `archive` folder, which the repository keeps, so a
fresh checkout skips it too. A run
folder made with another config than the plan's (name and out_dir aside) is refused by name.
Ctrl-C stops after the current training chunk; running the same command again continues.
Seeds go outermost, so that a first complete seed comes before the others.

Every evaluation uses the same `eval_seed` worlds (full reward R with r_goal 1000; the `fixed_seed`
protocol, or Table V's own): every row and seed meets the same episodes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from terranav_jax.exits import exit_now
from terranav_jax.report.plan import (Plan, PlanError, Row, evaluated_stage, evaluation_path, load_plan, row_config,
                                      run_state)


class Stopped(Exception):
    """Training was interrupted (Ctrl-C / SIGTERM): the run was saved and can be continued."""


def _comparable(plan: Plan, cfg_dict: dict) -> dict:
    """The config without its name and out_dir, a load source in the archive read as the same
    run's training folder (a row's sources are filled in from whichever of the two exists)."""
    kept, live = f"{plan.archive}/", f"{plan.out}/"

    def same(v):
        if isinstance(v, dict):
            return {k: same(x) for k, x in v.items()}
        if isinstance(v, list):
            return [same(x) for x in v]
        return live + v[len(kept):] if isinstance(v, str) and v.startswith(kept) else v

    return same({k: v for k, v in cfg_dict.items() if k not in ("name", "out_dir")})


def train_row(plan: Plan, row: Row, seed: int, log=print) -> None:
    """Trains (or continues) the row's run at `seed`."""
    from terranav_jax.train.config import ConfigError, to_dict
    from terranav_jax.train.rundir import create_run_dir, read_config
    from terranav_jax.train.run import run
    from terranav_jax.train.validate import validate

    cfg = row_config(plan, row, seed)
    run_dir = plan.run_dir(row.name, seed)
    if (run_dir / "config.yaml").exists():  # compared as read back: keys added since read their defaults
        saved = to_dict(read_config(run_dir))
        if _comparable(plan, saved) != _comparable(plan, to_dict(cfg)):
            raise PlanError(f"{run_dir}: made with another config than {plan.path}'s row {row.name!r}; move it "
                            f"away to train the row again")
    try:
        validate(cfg, check_sources=True)
    except ConfigError as e:
        raise PlanError(f"rows.{row.name} (seed {seed}): {e}") from None
    if not (run_dir / "config.yaml").exists():
        create_run_dir(cfg, run_dir)
    t0 = time.time()
    log(f"[reproduce] training {row.name} seed {seed} in {run_dir}")
    out = run(cfg, run_dir, progress=False)
    if out.get("interrupted"):
        raise Stopped(f"{row.name} seed {seed} was interrupted and saved; run the same command again to continue")
    log(f"[reproduce] trained {row.name} seed {seed} in {(time.time() - t0) / 60:.1f} min")


def evaluate_row(plan: Plan, row: Row, seed: int, log=print) -> list[Path]:
    """Evaluates each result of the row at `seed` on its scenes (skipping the JSONs there)."""
    from terranav_jax import evaluate as E

    paths, policies = [], {}
    for result in row.results:
        stage = evaluated_stage(row_config(plan, row, seed), result) if row.learned else row.policy
        episodes = plan.episodes(result)
        for scene in result.scenes:
            path = evaluation_path(plan, row, result, stage, seed, scene)
            paths.append(path)
            if path.exists():
                continue
            if stage not in policies:
                policies[stage] = (E.checkpoint_policy(plan.run_dir(row.name, seed), stage=stage, reward="R",
                                                       r_goal=1000.0) if row.learned else
                                   E.baseline_policy(row.policy, "R", row.control_dt))
            t0 = time.time()
            res = E.evaluate(scene, policies[stage], episodes, plan.eval_seed, result.protocol)
            res.save(path)
            log(f"[reproduce] {row.name} seed {seed} {stage} on {scene}: success "
                f"{res.metrics['success_rate']:.2f} ({episodes} {result.protocol} episodes, {time.time() - t0:.0f} s)")
    return paths


def reproduce(plan: Plan, train: bool = True, log=print) -> dict:
    """Trains, evaluates and writes results.json + RESULTS.md for whatever is finished."""
    from terranav_jax.report.archive import archive_row
    from terranav_jax.report.results import write_results
    from terranav_jax.train.programs import release_if_crowded

    t0 = time.time()
    try:
        for seed in plan.seeds:
            for row in plan.rows:
                if not row.learned and seed != plan.seeds[0]:
                    continue  # nothing trained: one evaluation serves every seed
                state = run_state(plan, row, seed)
                if state != "done":
                    if not train:
                        log(f"[reproduce] {row.name} seed {seed}: {state} (--no-train: not trained)")
                        continue
                    train_row(plan, row, seed, log)
                evaluate_row(plan, row, seed, log)
                archive_row(plan, row, seed)  # before any row loads it: a fresh checkout has it
                write_results(plan)  # each finished row lands in the tables at once
                if release_if_crowded():  # a plan compiles more programs than a process can map
                    log("[reproduce] released the kept compiled programs (memory maps past half the limit)")
    finally:  # whatever finished is in the tables, also after a Ctrl-C or an error
        out = write_results(plan)
        out["wall_s_this_call"] = time.time() - t0
        log(f"[reproduce] wrote {out['json']} and {out['markdown']} ({out['rows']} rows; "
            f"{(time.time() - t0) / 60:.1f} min in this call)")
    return out


def describe(plan: Plan) -> str:
    """The plan as a table of jobs: row, seed, state, and each result's budgets."""
    from terranav_jax.report.plan import result_budgets

    lines = [f"plan {plan.path}: seeds {list(plan.seeds)}, {plan.episodes_per_scene} episodes a scene, "
             f"run folders in {plan.out}"]
    for seed in plan.seeds:
        for row in plan.rows:
            parts = []
            for r in row.results:
                own, ref = result_budgets(plan, row, r, seed)
                parts.append(f"Table {r.table} {r.algorithm}" + (f" ({own:,} env steps, reference {r.reference} "
                                                                   f"{ref:,})" if ref is not None else
                                                                   f" ({own:,} env steps)" if own else ""))
            lines.append(f"  {row.name:>18} s{seed}  {run_state(plan, row, seed):7}  " + "; ".join(parts))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m terranav_jax.report.reproduce",
                                description="Train, evaluate and tabulate every row of Tables IV-VII "
                                            "over seeds (resumable: finished parts are skipped).")
    p.add_argument("--plan", default="configs/reproduce.yaml", help="the plan (default: %(default)s)")
    p.add_argument("--seeds", default=None, help="comma list overriding the plan's seeds, e.g. 0 or 0,1,2")
    p.add_argument("--rows", default=None, help="comma list of rows (and the rows they load from)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per scene of every evaluation (default: the plan's, and Table V's own)")
    p.add_argument("--no-train", action="store_true", help="evaluate and tabulate finished runs only")
    p.add_argument("--dry-run", action="store_true", help="print the jobs, their state and budgets, and exit")
    args = p.parse_args(argv)
    try:
        seeds = None if args.seeds is None else [int(s) for s in args.seeds.split(",") if s != ""]
    except ValueError:
        print(f"reproduce: error: --seeds: comma-separated integers, got {args.seeds!r}", file=sys.stderr)
        return 2
    rows = None if args.rows is None else [r for r in args.rows.split(",") if r]
    try:
        plan = load_plan(args.plan, seeds=seeds, rows=rows, episodes=args.episodes)
        if args.dry_run:
            print(describe(plan))
            return 0
        from terranav_jax.compilation_cache import enable_compilation_cache

        enable_compilation_cache()
        out = reproduce(plan, train=not args.no_train)
    except PlanError as e:
        print(f"reproduce: error: {e}", file=sys.stderr)
        return 2
    except Stopped as e:
        print(f"reproduce: {e}", file=sys.stderr)
        return 130
    except Exception as e:  # a training stop (diverged loss, full disk, broken checkpoint): one line
        from terranav_jax.evaluate import EvalError
        from terranav_jax.train.checkpoint import CheckpointError
        from terranav_jax.train.files import RunFileError
        from terranav_jax.train.run import TrainingDiverged

        if not isinstance(e, (TrainingDiverged, CheckpointError, RunFileError, EvalError)):
            raise
        print(f"reproduce: stopped: {e}", file=sys.stderr)
        return exit_now(1, __name__)
    except KeyboardInterrupt:  # the second Ctrl-C: the training threads are not waited for
        print("\nreproduce: aborted; run the same command again to continue", file=sys.stderr)
        return exit_now(130, __name__)
    print(f"results: {out['json']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
