"""The host side of training: stages (each once those it loads from are done, independent ones
side by side), logs, evaluation, checkpoints, resume, Ctrl-C.

Output of one run (`<out_dir>/<name>-<timestamp>/`, and a `<name>-latest` link to it):

  config.yaml                 the resolved config (every stage fully written out)
  summary.json                per stage: wall time, env steps, env-steps/s, greedy eval
  <stage>/episodes.csv        one row per finished training episode
  <stage>/iterations.csv      one row per iteration (vectorised env step)
  <stage>/evals.csv           one row per greedy evaluation (split: val during training, screen for
                              screen_episodes, test at the end): the metrics of its finished
                              episodes and, for one decided early, the bounds of its success rate
                              (planned_episodes, success_min, success_max: logs.success_bounds)
  <stage>/best/               select_best: the best validation parameters so far (orbax) + best.json
  <stage>/eval_final.json     the final greedy evaluation on the test episodes, in the evaluate
                              CLI's layout (metadata, `metrics`, per-episode `records`)
  <stage>/done.json           written when the stage is complete (resume skips it)
  <stage>/tb/                 TensorBoard events (tensorboardX), step = iteration
  <stage>/checkpoints/<it>/   orbax checkpoints (see checkpoint.py)
  <stage>/restart_<r>/        restarts > 1: each restart's own files as above; the kept one's
                              are copied up into <stage>/ (run_restarts)
"""

from __future__ import annotations

import queue
import shutil
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from terranav_jax.metrics import episode_metrics
from terranav_jax.nets import init_params, load_modules, param_shapes
from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train import files
from terranav_jax.train.checkpoint import stage_dir_has_checkpoint
from terranav_jax.train.config import ConfigError, RunConfig, StageConfig
from terranav_jax.train.resolve import net_config
from terranav_jax.train.dqn import Trainer, split_params
from terranav_jax.train.learners import make_trainer
from terranav_jax.train.evaluate import evaluate_policy, evaluator
from terranav_jax.train.keys import eval_key, restart_key, screen_key, validation_key
from terranav_jax.train.logs import StageLogger, describe, say
from terranav_jax.train.rundir import (check_resume_config, check_stage_paths, new_run_dir, source_dir, training_lock,
                                       stage_directory, stage_record)
from terranav_jax.train.selection import (BarStop, BestParams, best_restart, fewest_successes, reaches_stop_at,
                                          screen_passes, should_validate)


# ---------------------------------------------------------------- Ctrl-C
class StopFlag:
    """First Ctrl-C (or SIGTERM): finish the current chunk, save and exit. Second: abort at once."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        say("\n[train] Ctrl-C: stopping after the current chunk and saving a checkpoint "
            "(press again to abort without saving)")

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: no handlers
                pass
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


class TrainingDiverged(RuntimeError):
    """The loss became NaN or inf: the run stops without saving the chunk that diverged."""


# ---------------------------------------------------------------- one stage
def initial_params(run_dir: Path, cfg: RunConfig, stage: StageConfig, net_cfg, key) -> dict:
    """Fresh parameters with the stage's `load` modules copied from their sources."""
    params = init_params(net_cfg, key)
    for module, src in stage.transfer.load.items():
        path = source_dir(run_dir, cfg, src)
        if not stage_dir_has_checkpoint(path):
            raise ConfigError(f"stages.{stage.name}.load.{module}: no checkpoint at {str(path)!r}")
        try:
            source = ckpt_lib.load_params(path)
        except ckpt_lib.CheckpointError as e:
            raise ConfigError(f"stages.{stage.name}.load.{module}: {e}") from None
        try:
            params = load_modules(params, source, [module])
        except (KeyError, ValueError) as e:
            raise ConfigError(f"stages.{stage.name}.load.{module}: {e}") from None
    return jax.tree.map(jnp.asarray, params)


def prepare_stage(run_dir: Path, cfg: RunConfig, index: int, trainer: Trainer | None = None, resume: bool = True,
                  restart: int | None = None):
    """(trainer, state, meta) of a stage (or of one of its restarts): restored from its latest
    checkpoint, or fresh."""
    stage = cfg.stages[index].for_restart(restart or 0)
    net_cfg = net_config(cfg, stage)
    trainer = trainer or make_trainer(stage, net_cfg)
    key = restart_key(cfg, index, restart or 0)
    k_init, k_params = jax.random.split(key)
    ckpt = ckpt_lib.StageCheckpointer(stage_directory(run_dir, stage, restart))
    if resume and ckpt.latest_step() is not None:
        like = jax.eval_shape(trainer.init, k_init, param_shapes(net_cfg))
        where = f"stages[{index}]({stage.name})"

        def matches(meta, step):  # refuse a changed config before restoring its arrays
            check_resume_config(meta.get("stage_config"), stage_record(cfg, stage), where, step)

        try:
            state, meta = ckpt.restore(like, check_meta=matches)
        except ckpt_lib.CheckpointError as e:
            raise ConfigError(f"{where}: {e}") from None
        state = trainer.shard(state)  # onto the trainer's devices (sharded over several)
    else:
        params = initial_params(run_dir, cfg, stage, net_cfg, k_params)
        state = trainer.init_state(k_init, params)
        meta = {"iteration": 0, "wall_s": 0.0, "train_s": 0.0}
    return trainer, state, meta, ckpt


def validated_in(evals_csv: Path, iteration: int) -> bool:
    """Whether evals.csv has a validation row at `iteration`."""
    import csv

    if not evals_csv.exists():
        return False
    with evals_csv.open(newline="") as f:
        return any(row.get("split") == "val" and float(row.get("iteration") or -1) == iteration
                   for row in csv.DictReader(f))


def run_stage(run_dir: Path, cfg: RunConfig, index: int, stop: StopFlag, progress: bool = True,
              trainer: Trainer | None = None, restart: int | None = None,
              on_first_chunk: Callable[[], None] | None = None, bar_position: int = 0,
              started_after_s: float | None = None, bar_stop: BarStop | None = None) -> dict:
    """Trains, selects and evaluates one stage (or, with `restart`, one of its restarts, in
    its own directory with its own training key and its own `load` sources; see run_restarts).
    `on_first_chunk` is called once this call's first training chunk has run (or when there is
    none to run); `bar_position` is the progress bar's line; `started_after_s` (restarts side by
    side: how long after the first this one began) is recorded in its result; `bar_stop` (with
    selection.stop_at) is the board the stage's restarts stop by together (run_restarts; a
    stage without restarts makes its own)."""
    stage = cfg.stages[index].for_restart(restart or 0)
    stage_dir = stage_directory(run_dir, stage, restart)
    stage_dir.mkdir(parents=True, exist_ok=True)
    label = stage.name if restart is None else f"{stage.name}/restart_{restart}"
    t_start = time.time()
    trainer, state, meta, ckpt = prepare_stage(run_dir, cfg, index, trainer, restart=restart)
    iteration = int(meta["iteration"])
    wall_before, train_before = float(meta["wall_s"]), float(meta.get("train_s", 0.0))
    logger = StageLogger(stage_dir, stage, iteration if iteration > 0 else None, cfg.tensorboard)
    col, sel = stage.collection, stage.selection
    n_envs = col.num_envs
    total_env_steps = col.iterations * n_envs
    trained_s = 0.0  # this session's time in chunks (includes the first chunk's compile)
    steady = {"s": 0.0, "steps": 0}  # chunks after the first of this session: throughput without compiles

    record = stage_record(cfg, stage)

    def save(it):
        ckpt.save(it, state, {"iteration": it, "env_steps": it * n_envs, "stage": stage.name,
                              "wall_s": wall_before + time.time() - t_start, "train_s": train_before + trained_s,
                              "stage_config": record})

    def evaluate(num, key, need=0, first=0, before=None):  # screens, validations, tests: one compiled rollout
        recs = evaluate_policy(trainer.env, trainer.net, state.full_params(), key, num, capacity=sel.eval_episodes,
                               need=need, first=first)  # need > 0: stops once decided; the finished episodes count
        recs = {k: v[recs["finished"]] for k, v in recs.items()}
        if before is not None:  # the evaluation's first episodes ran before (a screen inside the validation)
            recs = {k: np.concatenate([before[k], v]) for k, v in recs.items()}
        return recs, episode_metrics(recs, control_dt=trainer.env.config.control_dt)

    def validate(screen_records):
        """The validation on its episodes; after a screen inside it (screen_in_validation), only
        the episodes the screen did not run, pooled with the screen's."""
        need = fewest_successes(stage, best, "val")
        if screen_records is None or not sel.screen_in_validation:
            return evaluate(sel.eval_episodes, validation_key(cfg, index), need)[1]
        have = int(np.sum(screen_records["success"]))
        return evaluate(sel.eval_episodes - len(screen_records["success"]), validation_key(cfg, index),
                        max(need - have, 0) if need else 0, first=len(screen_records["success"]),
                        before=screen_records)[1]

    def assess(it, whole_validation=False):
        """One evaluation point of the parameters at iteration `it`: the screen (with screening),
        then the validation when the screen passes, offered to select_best; `whole_validation`
        skips the screen (the stage's last parameters when nothing was kept before them).
        Returns (the log line, whether a validation ran, whether it reached stop_at)."""
        msg, screen, screened = f"[{label}] iteration {it}: greedy", None, None
        if sel.screen_episodes and not whole_validation:
            screened, screen = evaluate(sel.screen_episodes, validation_key(cfg, index) if
                                        sel.screen_in_validation else screen_key(cfg, index),
                                        fewest_successes(stage, best, "screen"))
            logger.evaluation(it, screen, split="screen", planned=sel.screen_episodes)
            msg += (decided(screen, sel.screen_episodes, "screen")
                    if screen["episodes"] < sel.screen_episodes else
                    f" screen success {screen['success_rate']:.2f} over {screen['episodes']} episodes")
        if not should_validate(stage, best, screen):  # under the floor, or too far under the best validation
            n = sel.screen_episodes
            need = next((s for s in range(n + 1) if screen_passes(stage, best, s / n)), n)
            return msg + f" (a validation needs {need} of {n} screen successes: no validation)", False, False
        summary = validate(screened)
        logger.evaluation(it, summary, split="val", planned=sel.eval_episodes)
        whole = summary["episodes"] == sel.eval_episodes  # else it cannot beat the best
        kept = whole and best is not None and best.offer(it, summary, state.full_params())
        msg += ("" if screen is None else ",") + (
            f" validation success {summary['success_rate']:.2f} over {summary['episodes']} episodes"
            + (" (best so far: kept)" if kept else "") if whole else decided(summary, sel.eval_episodes, "validation"))
        return msg, True, reaches_stop_at(stage, summary, summary["episodes"])

    def decided(summary, num, what):  # an evaluation that stopped early: what it could no longer reach
        return (f" {what} stopped after {summary['episodes']} of {num} episodes (decided: "
                f"{summary['episodes'] - round(summary['success_rate'] * summary['episodes'])} failures)")

    best = BestParams(stage_dir) if sel.select_best else None
    me = restart or 0
    stop_file = stage_dir / BarStop.FILE
    known = files.read_json(stop_file) if sel.stop_at and stop_file.exists() else None  # a stop decided before a crash
    if sel.stop_at and bar_stop is None:
        bar_stop = BarStop([me], *((known["iteration"], known["by"]) if known else ()))
    if known is None and bar_stop is not None and bar_stop.stop is not None and iteration >= bar_stop.stop:
        # another restart's validation decided the stop at an iteration this one had evaluated
        # and saved before a Ctrl-C or a crash (it did not wait to hear): it ends there too
        known = {"iteration": iteration, "by": bar_stop.by, "validated": validated_in(logger.evals.path, iteration)}
        files.write_json(stop_file, known)
    stopped = known if known and iteration >= known["iteration"] else None  # ... and saved: nothing left to train
    # the iteration of the last validation run (the final one is skipped when it would repeat it)
    validated_at = stopped["iteration"] if stopped and stopped["validated"] else -1

    greedy = None
    if sel.eval_episodes:  # compile the greedy evaluation in a thread while training runs
        greedy = evaluator(trainer.env, trainer.net, sel.eval_episodes)
        greedy.compile_async(state.full_params(), eval_key(cfg, index))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_env_steps, initial=iteration * n_envs, unit="env-step", unit_scale=True,
                   desc=f"[{index + 1}/{len(cfg.stages)}] {label}", dynamic_ncols=True, mininterval=1.0,
                   position=bar_position)
    interrupted = False
    try:
        while iteration < col.iterations and not stopped:
            t0 = time.time()
            state, metrics = trainer.chunk(state)
            metrics = jax.device_get(metrics)
            grad_steps = int(state.grad_steps)
            dt = time.time() - t0
            if on_first_chunk is not None and trained_s == 0:
                on_first_chunk()
            if trained_s > 0:
                steady["s"] += dt
                steady["steps"] += col.chunk_iterations * n_envs
            trained_s += dt
            first = iteration + 1
            bad = np.asarray(metrics["updated"]) & ~np.isfinite(np.asarray(metrics["loss"]))
            if bad.any():  # stop before anything of this chunk is saved: the last checkpoint stays good
                logger.close()
                raise TrainingDiverged(
                    f"{label}: the loss is not finite at iteration {first + int(np.argmax(bad))}; the last good "
                    f"checkpoint is iteration {ckpt.latest_step() or 0}. Continue from it with a smaller step, e.g. "
                    f"python -m terranav_jax.train --resume {run_dir} stages.{stage.name}.lr={stage.learner.lr / 3:.3g}")
            iteration = int(state.iteration)
            logger.chunk(metrics, first, grad_steps, wall_before + time.time() - t_start)
            if bar is not None:
                loss = np.nanmean(metrics["loss"]) if np.isfinite(metrics["loss"]).any() else float("nan")
                bar.set_postfix({"sps": f"{col.chunk_iterations * n_envs / dt:.0f}",
                                 "succ": f"{logger.train_success:.2f}", "eps": f"{metrics['epsilon'][-1]:.2f}",
                                 "loss": f"{loss:.3g}", "eps_done": logger.episodes_total}, refresh=False)
                bar.update(col.chunk_iterations * n_envs)
            else:
                say(f"[{label}] iteration {iteration}/{col.iterations} ({iteration * n_envs} env steps): "
                    f"{col.chunk_iterations * n_envs / dt:.0f} env-steps/s, train success (last 100 episodes) "
                    f"{logger.train_success:.2f}, eps {metrics['epsilon'][-1]:.2f}")
            if sel.eval_every and iteration % sel.eval_every == 0 and iteration < col.iterations \
                    and sel.eval_episodes:
                msg, validated, reached = assess(iteration)
                if validated:
                    validated_at = iteration
                if bar_stop is not None and bar_stop.post(me, iteration, reached, stop):
                    # the stage ends here (this restart's validation reached stop_at, or another's
                    # did at this iteration): the decision first, then the state, so a crash between
                    # the two replays to this iteration and stops again
                    stopped = {"iteration": iteration, "by": bar_stop.by, "validated": validated_at == iteration}
                    files.write_json(stop_file, stopped)
                    save(iteration)
                    msg += (f"; stop_at {sel.stop_at:.2f} reached" + ("" if bar_stop.by == me else
                            f" by restart {bar_stop.by}") + ": the stage stops here")
                if bar is not None:
                    bar.write(msg)
                else:
                    say(msg)
            if stopped:
                interrupted = stop.requested  # a Ctrl-C meanwhile: the stop is on disk, the rest on --resume
                break
            if stop.requested:
                save(iteration)
                interrupted = True
                break
            if col.checkpoint_every and iteration % col.checkpoint_every == 0 and iteration < col.iterations:
                save(iteration)
    finally:
        if bar is not None:
            bar.close()
        if on_first_chunk is not None:  # no chunk ran (or one failed): release whoever waits
            on_first_chunk()
        if bar_stop is not None:  # no other restart waits for this one any more
            bar_stop.end(me)
    if interrupted:
        logger.close()
        say(f"[train] saved {label} at iteration {iteration}; continue with --resume {run_dir}")
        if greedy is not None and greedy.compiling():  # exiting mid-compile aborts the process
            say("[train] waiting for the evaluation's background compile to finish before exiting")
            greedy.wait()
        return {"stage": stage.name, "interrupted": True, "iteration": iteration, "restart": restart}
    selected = None
    if best is not None:
        # the last parameters compete too, as every evaluation point does: screened, then
        # validated if the screen passes, or validated whole when nothing was kept before them
        # (unless they were just validated: a stage stopped at stop_at, where it would repeat)
        if validated_at != iteration:
            say(assess(iteration, whole_validation=best.info is None)[0])
        selected = dict(best.info)
        if selected["iteration"] != iteration:
            chosen = jax.tree.map(jnp.asarray, best.restore(jax.device_get(state.full_params())))
            trainable, _ = split_params(chosen, trainer.frozen)
            state = trainer.with_params(state, trainable)
            save(iteration)  # the stage's result (what later stages load) holds the selected parameters
        say(f"[{label}] select_best: parameters of iteration {selected['iteration']} "
            f"(validation success {selected['success_rate']:.2f})")
    if ckpt.latest_step() != iteration:
        save(iteration)
    result = {
        "stage": stage.name,
        **({} if restart is None else {"restart": restart}),
        **({} if started_after_s is None else {"started_after_s": started_after_s}),
        "scenario": stage.task.scenario,
        "modalities": list(stage.task.modalities),
        "iterations": iteration,
        "env_steps": iteration * n_envs,
        "train_s": train_before + trained_s,
        "env_steps_per_s": (iteration * n_envs) / max(train_before + trained_s, 1e-9),
        "steady_env_steps_per_s": steady["steps"] / steady["s"] if steady["s"] else None,
    }
    if selected is not None:
        result["selected"] = selected
    if stopped:
        result["stopped_at"] = stopped  # stop_at: the iteration the stage ended at, and the restart that reached it
    if sel.eval_episodes:
        t_eval = time.time()
        recs, summary = evaluate(sel.eval_episodes, eval_key(cfg, index))
        logger.evaluation(iteration, summary, split="test", planned=sel.eval_episodes)
        result["eval"] = summary
        result["eval_s"] = time.time() - t_eval
        result["success_bar"] = sel.success_bar
        result["passed_bar"] = bool(summary["success_rate"] >= sel.success_bar)
        # the evaluate CLI's JSON layout (its metadata keys, `metrics`, `records`)
        files.write_json(stage_dir / "eval_final.json", {
            "scenario": stage.task.scenario, "protocol": "random", "seed": None, "split": "test",
            "episodes": int(sel.eval_episodes), "policy": "greedy", "stage": stage.name,
            "modalities": list(stage.task.modalities), "control_dt": float(trainer.env.config.control_dt),
            "metrics": summary, "records": {k: v.tolist() for k, v in recs.items()}})
    result["wall_s"] = wall_before + time.time() - t_start
    files.write_json(stage_dir / "done.json", result)
    logger.close()
    ckpt.close()
    return result


def run_restarts(run_dir: Path, cfg: RunConfig, index: int, stop: StopFlag, progress: bool = True,
                 trainer: Trainer | None = None, bar_offset: int = 0) -> dict:
    """A stage with `restarts` = K > 1: K independent runs from the same start (the same
    loaded modules, or restart r's own where `load` lists one source per restart), each with
    its own training key (`restart_key`), in
    <stage>/restart_<r>/. They share the validation and the test episodes, and the restart
    whose kept parameters scored best on validation (select_best's order: success rate, then
    mean return; the lower index on a tie) becomes the stage's result: its files are copied
    up into <stage>/, which later stages load, and <stage>/done.json (written last) lists
    every restart. Each restart resumes on its own, and a finished one is not rerun.

    `selection.concurrent_restarts` of them train side by side (`_side_by_side`): a 32-env
    stage keeps about one core of a CPU busy, so two restarts take about the wall of one. The
    results are those of one after another. The stage's wall_s is the elapsed time (restarts
    side by side; for a resumed stage, from the restarts' own clocks) and env_steps_all_restarts
    counts all K runs. `bar_offset`: the first line of its progress bars."""
    stage = cfg.stages[index]
    trainer = trainer or make_trainer(stage, net_config(cfg, stage))  # one compile for every restart
    done = [stage_directory(run_dir, stage, r) / "done.json" for r in range(stage.selection.restarts)]
    pending = [r for r in range(stage.selection.restarts) if not done[r].exists()]
    width = min(stage.selection.concurrent_restarts, len(pending))
    t_call = time.time()
    bar_stop = None
    if stage.selection.stop_at:  # the restarts stop together; a stop decided before a crash stands
        marks = [files.read_json(p) for p in (stage_directory(run_dir, stage, r) / BarStop.FILE
                                              for r in range(stage.selection.restarts)) if p.exists()]
        first = min(marks, key=lambda m: (m["iteration"], m["by"]), default=None)
        bar_stop = BarStop(pending, *((first["iteration"], first["by"]) if first else ()))

    def one(r, first_chunk_done=None, line=0):
        return run_stage(run_dir, cfg, index, stop, progress, trainer, restart=r, on_first_chunk=first_chunk_done,
                         bar_position=bar_offset + line, started_after_s=time.time() - t_call if width > 1 else None,
                         bar_stop=bar_stop)

    outcomes = _side_by_side(pending, width, one, stop) if width > 1 else {}
    for r in pending:
        result = (outcomes.get(r, {"stage": stage.name, "interrupted": True, "restart": r}) if width > 1 else
                  one(r))
        if result.get("interrupted"):
            return result
        say(f"[train] {describe(result)}")
        if stop.requested and width == 1 and r != pending[-1]:
            return {"stage": stage.name, "interrupted": True, "restart": r}
    results = [files.read_json(d) for d in done]  # as a resumed run reads them (NaN -> null)
    best = best_restart(results)
    stage_dir = stage_directory(run_dir, stage)
    for item in stage_directory(run_dir, stage, best).iterdir():
        if item.name == "done.json":
            continue
        target = stage_dir / item.name
        if item.is_dir():
            shutil.copytree(item, target, dirs_exist_ok=True)
        else:
            shutil.copy2(item, target)
    out = dict(results[best])
    out.pop("restart")
    out.pop("started_after_s", None)
    side_by_side = stage.selection.concurrent_restarts > 1
    out.update({
        "restart": best,
        "restarts": [{"restart": r, "selected": res["selected"], "test_success_rate": res["eval"]["success_rate"],
                      "wall_s": res["wall_s"]} for r, res in enumerate(results)],
        "concurrent_restarts": stage.selection.concurrent_restarts,
        "wall_s": (max(res.get("started_after_s", 0.0) + res["wall_s"] for res in results) if side_by_side else
                   sum(res["wall_s"] for res in results)),
        "train_s": sum(res["train_s"] for res in results),
        "env_steps_all_restarts": sum(res["env_steps"] for res in results),
    })
    say(f"[{stage.name}] restarts: restart {best} kept (validation success "
        + ", ".join(f"{res['selected']['success_rate']:.2f}" for res in results) + ")")
    files.write_json(stage_dir / "done.json", out)
    return out


def _side_by_side(restarts: list[int], width: int, one: Callable, stop: StopFlag) -> dict:
    """{r: one(r, first_chunk_done, line)} with `width` restarts training at once, each in a
    thread. A restart starts once the one before it has run its first chunk, so the training
    program they share is traced and compiled once. An error in one stops the others (they
    save, as on Ctrl-C) and is raised when all have ended."""
    slots = threading.Semaphore(width)
    outcomes, errors, threads = {}, {}, []
    previous_ready = threading.Event()
    previous_ready.set()
    for n, r in enumerate(restarts):
        slots.acquire()
        previous_ready.wait()
        if errors or stop.requested:
            slots.release()
            break
        ready = threading.Event()

        def work(r=r, ready=ready, line=n % width):
            try:
                outcomes[r] = one(r, ready.set, line)
            except BaseException as e:  # noqa: BLE001 - raised below, once every restart has stopped
                errors[r] = e
                stop.requested = True
            finally:
                ready.set()
                slots.release()

        thread = threading.Thread(target=work, name=f"restart-{r}")
        thread.start()
        threads.append(thread)
        previous_ready = ready
    for thread in threads:
        thread.join()
    if errors:
        raise errors[min(errors)]
    return outcomes  # without the restarts that never started (stopped first)


# ---------------------------------------------------------------- the whole run
def stage_dependencies(cfg: RunConfig) -> dict[str, tuple[str, ...]]:
    """{stage: the stages of this run it loads from} (its `transfer.load` sources that name a
    stage; the others are folders outside the run). Validation allows only earlier stages."""
    names = [s.name for s in cfg.stages]
    deps = {}
    for stage in cfg.stages:
        sources = set()
        for src in stage.transfer.load.values():
            sources.update(src if isinstance(src, (list, tuple)) else [src])
        deps[stage.name] = tuple(n for n in names if n in sources)
    return deps


def _schedule(names: list[str], deps: dict, done: set, width: int, one: Callable, stop: StopFlag,
              on_result: Callable[[str, dict], None]) -> tuple[dict, str | None]:
    """Runs one(name, line) for every stage of `names` in threads: a stage starts once the stages
    it loads from are done, the first ready in config order, at most `width` at once (`line`:
    a free slot, 0 ... width - 1, for its progress bars). `on_result` is called in this thread
    as each stage ends. Nothing starts after a stop or an error; an error (in a stage or in
    `on_result`) stops the others (they save, as on Ctrl-C) and is raised once every stage has
    ended. Returns ({name: result} of the
    finished stages, the first interrupted stage or None)."""
    done, waiting = set(done), list(names)
    finished, errors, interrupted = {}, {}, None
    running: dict[str, int] = {}  # stage -> line
    ended: queue.Queue = queue.Queue()

    def work(name, line):
        try:
            ended.put((name, one(name, line), None))
        except BaseException as e:  # noqa: BLE001 - raised below, once every stage has stopped
            stop.requested = True
            ended.put((name, None, e))

    while True:
        while waiting and len(running) < width and not (stop.requested or errors):
            ready = [n for n in waiting if all(d in done for d in deps[n])]
            if not ready:
                break
            name = ready[0]
            waiting.remove(name)
            running[name] = min(set(range(width)) - set(running.values()))
            threading.Thread(target=work, args=(name, running[name]), name=f"stage-{name}").start()
        if not running:
            break
        try:
            name, result, error = ended.get(timeout=0.5)  # a timeout keeps Ctrl-C responsive
        except queue.Empty:
            continue
        del running[name]
        if error is not None:
            errors[name] = error
        elif result.get("interrupted"):
            interrupted = interrupted or name
        else:
            done.add(name)
            finished[name] = result
            try:
                on_result(name, result)
            except BaseException as e:  # noqa: BLE001 - e.g. a full disk: the running stages stop and save first
                stop.requested = True
                errors[name] = e
    if errors:
        raise errors[next(n for n in names if n in errors)]
    return finished, interrupted


def scheduled_wall(cfg: RunConfig, results: dict) -> float:
    """The run's wall clock with each stage taking the wall it took (`results[name]['wall_s']`)
    and starting as `run` starts it: once the stages it loads from are done, the first ready in
    config order, at most `concurrent_stages` at once. One after another it is the sum; a
    resumed run gets the wall it would have had in one go."""
    deps, width = stage_dependencies(cfg), cfg.concurrent_stages
    waiting = [s.name for s in cfg.stages]
    done, running, now = set(), {}, 0.0  # running: stage -> its end
    while waiting or running:
        for name in [n for n in waiting if all(d in done for d in deps[n])]:
            if len(running) < width:
                running[name] = now + float(results[name]["wall_s"])
                waiting.remove(name)
        if not running:  # a stage that waits for one not in the run (never here: validated)
            break
        name = min(running, key=running.get)
        now = running.pop(name)
        done.add(name)
    return now


def run(cfg: RunConfig, run_dir: Path | None = None, progress: bool = True) -> dict:
    """Runs (or, with an existing run_dir, resumes) every stage: each once the stages it loads
    from are done, `concurrent_stages` at most side by side (the same results as one after
    another: a stage's training depends only on its keys and what it loads)."""
    run_dir = Path(run_dir) if run_dir is not None else new_run_dir(cfg)
    say(f"[train] run directory: {run_dir}")
    check_stage_paths(run_dir, cfg)
    results = {}
    summary_path = run_dir / "summary.json"
    if summary_path.exists():  # derived from the stages' done.json: rebuilt when unreadable
        try:
            results = files.read_json(summary_path).get("stages", {})
        except files.RunFileError as e:
            say(f"[train] {e}; rebuilding it from the stages' done.json")
    index = {stage.name: i for i, stage in enumerate(cfg.stages)}
    width = max(stage.selection.concurrent_restarts for stage in cfg.stages)  # progress-bar lines per slot

    def ordered():
        return {s.name: results[s.name] for s in cfg.stages if s.name in results}

    def one(name, line):
        i = index[name]
        if cfg.stages[i].selection.restarts > 1:
            return run_restarts(run_dir, cfg, i, stop, progress, bar_offset=line * width)
        return run_stage(run_dir, cfg, i, stop, progress, bar_position=line * width)

    def on_result(name, result):
        results[name] = result
        say(f"[train] {describe(result)}")
        files.write_json(summary_path, {"run_dir": str(run_dir), "stages": ordered()})

    t_call = time.time()
    with training_lock(run_dir), StopFlag() as stop:
        done = set()
        for stage in cfg.stages:
            if (run_dir / stage.name / "done.json").exists():
                results[stage.name] = files.read_json(run_dir / stage.name / "done.json")
                done.add(stage.name)
        pending = [s.name for s in cfg.stages if s.name not in done]
        finished, interrupted = _schedule(pending, stage_dependencies(cfg), done, cfg.concurrent_stages, one, stop,
                                          on_result)
        if interrupted or len(done) + len(finished) < len(cfg.stages):
            out = {"run_dir": str(run_dir), "stages": ordered()}
            if interrupted:
                out["interrupted_in"] = interrupted
            files.write_json(summary_path, out)
            return {**out, "interrupted": True}
    out = {"run_dir": str(run_dir), "stages": ordered(), "total_wall_s": scheduled_wall(cfg, results),
           "concurrent_stages": cfg.concurrent_stages, "elapsed_s": time.time() - t_call}
    files.write_json(summary_path, out)
    return out
