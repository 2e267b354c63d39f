"""The host side of training: stages in order, logs, evaluation, checkpoints, resume, Ctrl-C.

Output of one run (`<out_dir>/<name>-<timestamp>/`, and a `<name>-latest` link to it):

  config.yaml                 the resolved config (every stage fully written out)
  summary.json                per stage: wall time, env steps, env-steps/s, greedy eval
  <stage>/episodes.csv        one row per finished training episode
  <stage>/iterations.csv      one row per iteration (vectorised env step)
  <stage>/evals.csv           one row per greedy evaluation (split: val during training, screen for
                              screen_episodes, test at the end)
  <stage>/best/               select_best: the best validation parameters so far (orbax) + best.json
  <stage>/eval_final.json     the final greedy evaluation (summary + per-episode records)
  <stage>/done.json           written when the stage is complete (resume skips it)
  <stage>/tb/                 TensorBoard events (tensorboardX), step = iteration
  <stage>/checkpoints/<it>/   orbax checkpoints (see checkpoint.py)
  <stage>/restart_<r>/        restarts > 1: each restart's own files as above; the kept one's
                              are copied up into <stage>/ (run_restarts)
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import math
import os
import shutil
import signal
import sys
import time
from collections import deque
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from terranav_jax.nets import init_params, load_modules, param_shapes
from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train import files
from terranav_jax.train.config import ConfigError, RunConfig, StageConfig, net_config, stage_dir_has_checkpoint, to_dict
from terranav_jax.train.dqn import EPISODE_KEYS, REWARD_TERM_KEYS, Trainer, make_train, split_params
from terranav_jax.train.evaluate import evaluate_policy, evaluator, summarize

ITER_KEYS = ("loss", "q_mean", "epsilon", "reward_mean", "invalid_frac") + REWARD_TERM_KEYS


def enable_compilation_cache(path: str | os.PathLike | None = None) -> None:
    """JAX's persistent compilation cache in <repo>/.cache/jax (or $JAX_COMPILATION_CACHE_DIR)."""
    from terranav_jax.train.config import REPO_ROOT

    if path is None:
        path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or REPO_ROOT / ".cache" / "jax"
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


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
        print("\n[train] Ctrl-C: stopping after the current chunk and saving a checkpoint "
              "(press again to abort without saving)", file=sys.stderr, flush=True)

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


# ---------------------------------------------------------------- run directory
class TrainingDiverged(RuntimeError):
    """The loss became NaN or inf: the run stops without saving the chunk that diverged."""


def new_run_dir(cfg: RunConfig) -> Path:
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out / f"{cfg.name}-{stamp}"
    n = 1
    while run_dir.exists():
        n += 1
        run_dir = out / f"{cfg.name}-{stamp}-{n}"
    run_dir.mkdir(parents=True)
    files.write_text(run_dir / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
    link = out / f"{cfg.name}-latest"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(run_dir.name)
    except OSError:
        pass
    return run_dir


def read_run_config(run_dir, overrides: list[str] | None = None) -> RunConfig:
    """A run's saved config.yaml, with `overrides` (key=value) applied and written back: a resumed
    stage checks that its checkpoint's config allows the change (`check_resume_config`)."""
    from terranav_jax.train.config import apply_overrides, build_config, validate

    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise ConfigError(f"--resume: {str(run_dir)!r} has no config.yaml (not a run directory)")
    try:
        data = files.read_yaml(path)
    except files.RunFileError as e:
        raise ConfigError(str(e)) from None
    try:
        cfg = build_config(apply_overrides(data, overrides or []))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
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
        dirs = [stage_directory(run_dir, stage)] + [stage_directory(run_dir, stage, r) for r in range(stage.restarts)]
        for d in dirs:
            steps = ckpt_lib.complete_steps(d / "checkpoints")
            if not steps or (d / "done.json").exists():
                continue
            try:
                meta = ckpt_lib.read_meta(d, steps[-1])
            except Exception:  # noqa: BLE001 - unreadable: the restore reports it and falls back
                continue
            check_resume_config(meta.get("stage_config"), stage_record(cfg, stage), f"stages[{i}]({stage.name})",
                                steps[-1])


# Keys a resumed stage may change against its checkpoint; every other key fixes the state's
# shapes (num_envs, buffer_size, the network, the sensors) or what the saved steps meant.
RESUME_MAY_CHANGE = ("iterations", "lr", "lr_end", "max_grad_norm", "eval_every", "eval_episodes", "screen_episodes",
                     "screen_margin", "checkpoint_every", "success_bar", "select_best", "restarts")


def stage_record(cfg: RunConfig, stage: StageConfig) -> dict:
    """What a checkpoint remembers of its stage's config: every stage key and the network."""
    import json

    record = to_dict(dataclasses.replace(cfg, stages=(stage,)))["stages"][0]
    record["net"] = dataclasses.asdict(net_config(cfg, stage))
    return json.loads(json.dumps(record))  # as the checkpoint's JSON meta reads back (lists, not tuples)


def check_resume_config(saved: dict | None, current: dict, where: str, step: int) -> None:
    """ConfigError naming the keys when a resumed stage's config differs from its checkpoint's
    in anything but RESUME_MAY_CHANGE."""
    if saved is None:  # a checkpoint from before configs were recorded: the restore checks shapes
        return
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


# ---------------------------------------------------------------- logs
class CsvLog:
    def __init__(self, path: Path, fields: list[str], keep_until: int | None):
        self.path = path
        self.fields = fields
        if keep_until is not None and path.exists():
            # resume: drop rows written after the checkpoint we continue from (and a last row a
            # kill cut short), then rewrite the file atomically
            import io

            rows = []
            with path.open(newline="") as f:
                for r in csv.DictReader(f):
                    try:
                        if None not in r.values() and int(float(r["iteration"])) <= keep_until:
                            rows.append(r)
                    except (KeyError, TypeError, ValueError):
                        continue
            buf = io.StringIO()
            w = csv.DictWriter(buf, fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
            files.write_text(path, buf.getvalue())
        elif path.exists():
            path.unlink()
        new = not path.exists()
        self.file = path.open("a", newline="")
        self.writer = csv.DictWriter(self.file, fields, extrasaction="ignore")
        if new:
            self.writer.writeheader()

    def write(self, rows):
        try:
            self.writer.writerows(rows)
            self.file.flush()
        except OSError as e:
            raise files.RunFileError(f"{self.path}: cannot write ({e.strerror or e}); the checkpoints are intact: "
                                     f"free the space and --resume") from None

    def close(self):
        self.file.close()


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else f"{float(v):.6g}"
    return v


class StageLogger:
    def __init__(self, stage_dir: Path, stage: StageConfig, start_iteration: int | None, tensorboard: bool):
        keep = start_iteration  # None: fresh stage, the logs start empty
        self.stage = stage
        self.episodes = CsvLog(stage_dir / "episodes.csv",
                               ["iteration", "env_steps", "env", *EPISODE_KEYS], keep)
        self.iterations = CsvLog(stage_dir / "iterations.csv",
                                 ["iteration", "env_steps", "grad_steps", "episodes", "successes", "wall_s", *ITER_KEYS],
                                 keep)
        self.evals = CsvLog(stage_dir / "evals.csv", ["iteration", "env_steps", "split", "success_rate", "collision_rate",
                                                        "overturn_rate", "timeout_rate", "out_of_bounds_rate",
                                                        "episode_return_mean", "episode_length_mean", "speed_mean_mean"],
                            keep)
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(stage_dir / "tb"), purge_step=(keep + 1) if keep else None)
        self.recent = deque(maxlen=100)  # training-episode successes for the progress bar
        self.episodes_total = 0

    def chunk(self, metrics: dict, first_iteration: int, grad_steps: int, wall_s: float):
        """metrics: numpy arrays (chunk, ...) of one chunk; first_iteration: its first index (1-based)."""
        n_envs = self.stage.num_envs
        done = metrics["episode_done"]
        ep_rows, it_rows = [], []
        for t in range(done.shape[0]):
            it = first_iteration + t
            for e in np.nonzero(done[t])[0]:
                row = {"iteration": it, "env_steps": it * n_envs, "env": int(e)}
                row.update({k: _fmt(metrics[k][t, e]) for k in EPISODE_KEYS})
                ep_rows.append(row)
                self.recent.append(bool(metrics["success"][t, e]))
                if self.tb is not None:
                    self.tb.add_scalar("episode/return", float(metrics["episode_return"][t, e]), it)
                    self.tb.add_scalar("episode/length", float(metrics["episode_length"][t, e]), it)
                    self.tb.add_scalar("episode/success", float(metrics["success"][t, e]), it)
            row = {"iteration": it, "env_steps": it * n_envs, "grad_steps": "", "episodes": int(done[t].sum()),
                   "successes": int((done[t] & metrics["success"][t]).sum()), "wall_s": ""}
            row.update({k: _fmt(metrics[k][t]) for k in ITER_KEYS})
            it_rows.append(row)
            if self.tb is not None:
                for k in ("loss", "q_mean", "epsilon", "reward_mean"):
                    v = float(metrics[k][t])
                    if not math.isnan(v):
                        self.tb.add_scalar(f"train/{k}", v, it)
        it_rows[-1]["grad_steps"] = grad_steps
        it_rows[-1]["wall_s"] = f"{wall_s:.1f}"
        self.episodes_total += len(ep_rows)
        self.episodes.write(ep_rows)
        self.iterations.write(it_rows)
        if self.tb is not None:
            self.tb.flush()

    def evaluation(self, iteration: int, summary: dict, split: str = "test"):
        row = {"iteration": iteration, "env_steps": iteration * self.stage.num_envs, "split": split,
               "success_rate": summary["success_rate"], **summary}
        self.evals.write([{k: _fmt(v) for k, v in row.items()}])
        if self.tb is not None:
            for k in ("success_rate", "collision_rate", "overturn_rate", "episode_return_mean"):
                self.tb.add_scalar(f"eval_{split}/{k}", summary[k], iteration)
            self.tb.flush()

    @property
    def train_success(self) -> float:
        return float(np.mean(self.recent)) if self.recent else float("nan")

    def close(self):
        for log in (self.episodes, self.iterations, self.evals):
            log.close()
        if self.tb is not None:
            self.tb.close()


# ---------------------------------------------------------------- one stage
def initial_params(run_dir: Path, cfg: RunConfig, stage: StageConfig, net_cfg, key) -> dict:
    """Fresh parameters with the stage's `load` modules copied from their sources."""
    params = init_params(net_cfg, key)
    for module, src in stage.load.items():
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


def stage_key(cfg: RunConfig, index: int):
    return jax.random.fold_in(jax.random.PRNGKey(cfg.seed), index)


def restart_key(cfg: RunConfig, index: int, restart: int):
    """Training key of one of a stage's `restarts`: restart 0 is the stage's own key, so a
    stage with restarts > 1 repeats its single run as restart 0."""
    key = stage_key(cfg, index)
    return key if restart == 0 else jax.random.fold_in(key, 30_000 + restart)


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


def prepare_stage(run_dir: Path, cfg: RunConfig, index: int, trainer: Trainer | None = None, resume: bool = True,
                  restart: int | None = None):
    """(trainer, state, meta) of a stage (or of one of its restarts): restored from its latest
    checkpoint, or fresh."""
    stage = cfg.stages[index]
    net_cfg = net_config(cfg, stage)
    trainer = trainer or make_train(stage, net_cfg)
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


def eval_key(cfg: RunConfig, index: int):
    """The test episodes of a stage's final evaluation."""
    return jax.random.fold_in(stage_key(cfg, index), 10_000)


def validation_key(cfg: RunConfig, index: int):
    """The validation episodes of the evaluations during training (other worlds than the test's)."""
    return jax.random.fold_in(stage_key(cfg, index), 20_000)


def screen_key(cfg: RunConfig, index: int):
    """The screening episodes of `screen_episodes` (neither validation nor test worlds)."""
    return jax.random.fold_in(stage_key(cfg, index), 40_000)


def should_validate(stage: StageConfig, best: "BestParams | None", screen: dict | None) -> bool:
    """Whether a full validation runs after this screen (always without screening)."""
    if screen is None or best is None or best.info is None:
        return True
    return screen["success_rate"] >= best.info["success_rate"] - stage.screen_margin - 1e-9


class BestParams:
    """select_best: the best validation parameters of a stage, kept atomically in <stage>/best/.

    `best.json` ({iteration, success_rate, episode_return_mean}) is written after the orbax
    save completes, so a half-written save is never taken for the best (resume reads both).
    """

    def __init__(self, stage_dir: Path):
        self.dir = stage_dir / "best"
        self.info_path = stage_dir / "best.json"
        self.info = files.read_json(self.info_path) if self.info_path.exists() else None
        old = self.dir.with_name("best.old")
        if not self.dir.exists() and old.exists():  # interrupted between the two renames of `offer`
            old.rename(self.dir)

    @staticmethod
    def score(summary: dict) -> tuple[float, float]:
        return float(summary["success_rate"]), float(summary["episode_return_mean"])

    def offer(self, iteration: int, summary: dict, params) -> bool:
        """Keeps `params` when they beat the best so far; True when they did."""
        if self.info is not None and self.score(summary) <= (self.info["success_rate"], self.info["episode_return_mean"]):
            return False
        import orbax.checkpoint as ocp

        import shutil

        tmp, old = self.dir.with_name("best.tmp"), self.dir.with_name("best.old")
        if tmp.exists():
            shutil.rmtree(tmp)
        with ocp.StandardCheckpointer() as saver:
            saver.save(tmp.resolve(), jax.device_get(params))
        if self.dir.exists():  # keep the previous best until the new one is in place
            if old.exists():
                shutil.rmtree(old)
            self.dir.rename(old)
        tmp.rename(self.dir)
        self.info = {"iteration": int(iteration), "success_rate": float(summary["success_rate"]),
                     "episode_return_mean": float(summary["episode_return_mean"])}
        files.write_json(self.info_path, self.info)
        if old.exists():
            shutil.rmtree(old)
        return True

    def restore(self, like):
        import orbax.checkpoint as ocp

        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), like)
        with ocp.StandardCheckpointer() as loader:
            return loader.restore(self.dir.resolve(), abstract)


def run_stage(run_dir: Path, cfg: RunConfig, index: int, stop: StopFlag, progress: bool = True,
              trainer: Trainer | None = None, restart: int | None = None) -> dict:
    """Trains, selects and evaluates one stage (or, with `restart`, one of its restarts, in
    its own directory with its own training key; see run_restarts)."""
    stage = cfg.stages[index]
    stage_dir = stage_directory(run_dir, stage, restart)
    stage_dir.mkdir(parents=True, exist_ok=True)
    label = stage.name if restart is None else f"{stage.name}/restart_{restart}"
    t_start = time.time()
    trainer, state, meta, ckpt = prepare_stage(run_dir, cfg, index, trainer, restart=restart)
    iteration = int(meta["iteration"])
    wall_before, train_before = float(meta["wall_s"]), float(meta.get("train_s", 0.0))
    logger = StageLogger(stage_dir, stage, iteration if iteration > 0 else None, cfg.tensorboard)
    n_envs = stage.num_envs
    total_env_steps = stage.iterations * n_envs
    trained_s = 0.0  # this session's time in chunks (includes the first chunk's compile)
    steady = {"s": 0.0, "steps": 0}  # chunks after the first of this session: throughput without compiles

    record = stage_record(cfg, stage)

    def save(it):
        ckpt.save(it, state, {"iteration": it, "env_steps": it * n_envs, "stage": stage.name,
                              "wall_s": wall_before + time.time() - t_start, "train_s": train_before + trained_s,
                              "stage_config": record})

    def evaluate(num, key):  # screens, validations and tests: one compiled rollout (capacity eval_episodes)
        recs = evaluate_policy(trainer.env, trainer.net, state.full_params(), key, num, capacity=stage.eval_episodes)
        return recs, summarize(recs)

    best = BestParams(stage_dir) if stage.select_best else None

    if stage.eval_episodes:  # compile the greedy evaluation in a thread while training runs
        evaluator(trainer.env, trainer.net, stage.eval_episodes).compile_async(state.full_params(), eval_key(cfg, index))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_env_steps, initial=iteration * n_envs, unit="env-step", unit_scale=True,
                   desc=f"[{index + 1}/{len(cfg.stages)}] {label}", dynamic_ncols=True, mininterval=1.0)
    interrupted = False
    try:
        while iteration < stage.iterations:
            t0 = time.time()
            state, metrics = trainer.chunk(state)
            metrics = jax.device_get(metrics)
            grad_steps = int(state.grad_steps)
            dt = time.time() - t0
            if trained_s > 0:
                steady["s"] += dt
                steady["steps"] += stage.chunk_iterations * n_envs
            trained_s += dt
            first = iteration + 1
            bad = np.asarray(metrics["updated"]) & ~np.isfinite(np.asarray(metrics["loss"]))
            if bad.any():  # stop before anything of this chunk is saved: the last checkpoint stays good
                logger.close()
                raise TrainingDiverged(
                    f"{label}: the loss is not finite at iteration {first + int(np.argmax(bad))}; the last good "
                    f"checkpoint is iteration {ckpt.latest_step() or 0}. Continue from it with a smaller step, e.g. "
                    f"python -m terranav_jax.train --resume {run_dir} stages.{stage.name}.lr={stage.lr / 3:.3g}")
            iteration = int(state.iteration)
            logger.chunk(metrics, first, grad_steps, wall_before + time.time() - t_start)
            if bar is not None:
                loss = np.nanmean(metrics["loss"]) if np.isfinite(metrics["loss"]).any() else float("nan")
                bar.set_postfix({"sps": f"{stage.chunk_iterations * n_envs / dt:.0f}",
                                 "succ": f"{logger.train_success:.2f}", "eps": f"{metrics['epsilon'][-1]:.2f}",
                                 "loss": f"{loss:.3g}", "eps_done": logger.episodes_total}, refresh=False)
                bar.update(stage.chunk_iterations * n_envs)
            else:
                print(f"[{label}] iteration {iteration}/{stage.iterations} ({iteration * n_envs} env steps): "
                      f"{stage.chunk_iterations * n_envs / dt:.0f} env-steps/s, train success (last 100 episodes) "
                      f"{logger.train_success:.2f}, eps {metrics['epsilon'][-1]:.2f}", file=sys.stderr, flush=True)
            if stage.eval_every and iteration % stage.eval_every == 0 and iteration < stage.iterations \
                    and stage.eval_episodes:
                msg, screen = f"[{label}] iteration {iteration}: greedy", None
                if stage.screen_episodes:
                    _, screen = evaluate(stage.screen_episodes, screen_key(cfg, index))
                    logger.evaluation(iteration, screen, split="screen")
                    msg += f" screen success {screen['success_rate']:.2f} over {screen['episodes']} episodes"
                if should_validate(stage, best, screen):
                    _, summary = evaluate(stage.eval_episodes, validation_key(cfg, index))
                    logger.evaluation(iteration, summary, split="val")
                    kept = best is not None and best.offer(iteration, summary, state.full_params())
                    msg += ("" if screen is None else ",") + (
                        f" validation success {summary['success_rate']:.2f} over {summary['episodes']} episodes"
                        + (" (best so far: kept)" if kept else ""))
                else:
                    msg += (f" (under the best validation {best.info['success_rate']:.2f} minus "
                            f"{stage.screen_margin:g}: no validation)")
                if bar is not None:
                    bar.write(msg)
                else:
                    print(msg, file=sys.stderr, flush=True)
            if stop.requested:
                save(iteration)
                interrupted = True
                break
            if stage.checkpoint_every and iteration % stage.checkpoint_every == 0 and iteration < stage.iterations:
                save(iteration)
    finally:
        if bar is not None:
            bar.close()
    if interrupted:
        logger.close()
        print(f"[train] saved {label} at iteration {iteration}; continue with --resume {run_dir}",
              file=sys.stderr, flush=True)
        return {"stage": stage.name, "interrupted": True, "iteration": iteration, "restart": restart}
    selected = None
    if best is not None:  # the last parameters compete too, on the same validation episodes
        _, summary = evaluate(stage.eval_episodes, validation_key(cfg, index))
        logger.evaluation(iteration, summary, split="val")
        best.offer(iteration, summary, state.full_params())
        selected = dict(best.info)
        if selected["iteration"] != iteration:
            chosen = jax.tree.map(jnp.asarray, best.restore(jax.device_get(state.full_params())))
            trainable, _ = split_params(chosen, trainer.frozen)
            state = state.replace(params=trainable, target_params=trainable)
            save(iteration)  # the stage's result (what later stages load) holds the selected parameters
        print(f"[{label}] select_best: parameters of iteration {selected['iteration']} "
              f"(validation success {selected['success_rate']:.2f})", file=sys.stderr, flush=True)
    if ckpt.latest_step() != iteration:
        save(iteration)
    result = {
        "stage": stage.name,
        **({} if restart is None else {"restart": restart}),
        "scenario": stage.scenario,
        "modalities": list(stage.modalities),
        "iterations": iteration,
        "env_steps": iteration * n_envs,
        "train_s": train_before + trained_s,
        "env_steps_per_s": (iteration * n_envs) / max(train_before + trained_s, 1e-9),
        "steady_env_steps_per_s": steady["steps"] / steady["s"] if steady["s"] else None,
    }
    if selected is not None:
        result["selected"] = selected
    if stage.eval_episodes:
        t_eval = time.time()
        recs, summary = evaluate(stage.eval_episodes, eval_key(cfg, index))
        logger.evaluation(iteration, summary, split="test")
        result["eval"] = summary
        result["eval_s"] = time.time() - t_eval
        result["success_bar"] = stage.success_bar
        result["passed_bar"] = bool(summary["success_rate"] >= stage.success_bar)
        files.write_json(stage_dir / "eval_final.json",
                         {"summary": summary, "records": {k: v.tolist() for k, v in recs.items()}})
    result["wall_s"] = wall_before + time.time() - t_start
    files.write_json(stage_dir / "done.json", result)
    logger.close()
    ckpt.close()
    return result


def describe(result: dict) -> str:
    name = result["stage"]
    if "restarts" in result:
        name += f" (restart {result['restart']} of {len(result['restarts'])} kept; times are for all)"
    elif result.get("restart") is not None:
        name += f"/restart_{result['restart']}"
    s = (f"{name}: {result['wall_s'] / 60:.1f} min wall, {result['env_steps']} env steps, "
         f"{result['env_steps_per_s']:.0f} env-steps/s overall"
         + (f", {result['steady_env_steps_per_s']:.0f} after the first chunk" if result.get('steady_env_steps_per_s') else ""))
    if "eval" in result:
        e = result["eval"]
        s += (f"; greedy eval over {e['episodes']} episodes: success {e['success_rate']:.1%} "
              f"(bar {result['success_bar']:.0%}), collision {e['collision_rate']:.1%}, "
              f"overturn {e['overturn_rate']:.1%}, timeout {e['timeout_rate']:.1%}")
    return s


def run_restarts(run_dir: Path, cfg: RunConfig, index: int, stop: StopFlag, progress: bool = True,
                 trainer: Trainer | None = None) -> dict:
    """A stage with `restarts` = K > 1: K independent runs from the same start (the same
    loaded modules), each with its own training key (`restart_key`), in
    <stage>/restart_<r>/. They share the validation and the test episodes, and the restart
    whose kept parameters scored best on validation (select_best's order: success rate, then
    mean return; the lower index on a tie) becomes the stage's result: its files are copied
    up into <stage>/, which later stages load, and <stage>/done.json (written last) lists
    every restart. Its wall_s and env_steps count all K runs. Each restart resumes on its
    own, and a finished one is not rerun."""
    stage = cfg.stages[index]
    trainer = trainer or make_train(stage, net_config(cfg, stage))  # one compile for every restart
    results = []
    for r in range(stage.restarts):
        done = stage_directory(run_dir, stage, r) / "done.json"
        if done.exists():
            results.append(files.read_json(done))
            continue
        result = run_stage(run_dir, cfg, index, stop, progress, trainer, restart=r)
        if result.get("interrupted"):
            return result
        print(f"[train] {describe(result)}", file=sys.stderr, flush=True)
        results.append(files.read_json(done))  # as a resumed run reads it (NaN -> null)
        if stop.requested:
            return {"stage": stage.name, "interrupted": True, "restart": r}
    score = [(res["selected"]["success_rate"], res["selected"]["episode_return_mean"], -r)
             for r, res in enumerate(results)]
    best = max(range(len(results)), key=lambda r: score[r])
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
    out.update({
        "restart": best,
        "restarts": [{"restart": r, "selected": res["selected"], "test_success_rate": res["eval"]["success_rate"],
                      "wall_s": res["wall_s"]} for r, res in enumerate(results)],
        "wall_s": sum(res["wall_s"] for res in results),
        "train_s": sum(res["train_s"] for res in results),
        "env_steps_all_restarts": sum(res["env_steps"] for res in results),
    })
    print(f"[{stage.name}] restarts: restart {best} kept (validation success "
          + ", ".join(f"{res['selected']['success_rate']:.2f}" for res in results) + ")", file=sys.stderr, flush=True)
    files.write_json(stage_dir / "done.json", out)
    return out


# ---------------------------------------------------------------- the whole run
def run(cfg: RunConfig, run_dir: Path | None = None, progress: bool = True) -> dict:
    """Runs (or, with an existing run_dir, resumes) every stage in order."""
    run_dir = Path(run_dir) if run_dir is not None else new_run_dir(cfg)
    print(f"[train] run directory: {run_dir}", file=sys.stderr, flush=True)
    check_stage_paths(run_dir, cfg)
    results = {}
    summary_path = run_dir / "summary.json"
    if summary_path.exists():  # derived from the stages' done.json: rebuilt when unreadable
        try:
            results = files.read_json(summary_path).get("stages", {})
        except files.RunFileError as e:
            print(f"[train] {e}; rebuilding it from the stages' done.json", file=sys.stderr, flush=True)
    with StopFlag() as stop:
        for i, stage in enumerate(cfg.stages):
            done = run_dir / stage.name / "done.json"
            if done.exists():
                results[stage.name] = files.read_json(done)
                continue
            if stage.restarts > 1:
                result = run_restarts(run_dir, cfg, i, stop, progress)
            else:
                result = run_stage(run_dir, cfg, i, stop, progress)
            if result.get("interrupted"):
                files.write_json(summary_path, {"run_dir": str(run_dir), "stages": results,
                                                "interrupted_in": stage.name})
                return {"run_dir": str(run_dir), "stages": results, "interrupted": True}
            results[stage.name] = result
            print(f"[train] {describe(result)}", file=sys.stderr, flush=True)
            files.write_json(summary_path, {"run_dir": str(run_dir), "stages": results})
            if stop.requested:
                return {"run_dir": str(run_dir), "stages": results, "interrupted": True}
    total = sum(r["wall_s"] for r in results.values())
    out = {"run_dir": str(run_dir), "stages": results, "total_wall_s": total}
    files.write_json(summary_path, out)
    return out
