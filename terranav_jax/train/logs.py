"""A stage's logs: episodes.csv, iterations.csv, evals.csv (rewritten up to the checkpoint on
resume), TensorBoard events, and the one-line stage description the CLI prints."""

from __future__ import annotations

import csv
import math
import sys
import threading
from collections import deque
from pathlib import Path

import numpy as np

from terranav_jax.metrics import EXTRA_KEYS, METRIC_KEYS
from terranav_jax.train import files
from terranav_jax.train.config import StageConfig
from terranav_jax.train.dqn import EPISODE_KEYS, REWARD_TERM_KEYS


_SAY = threading.RLock()  # reentrant: the Ctrl-C handler may say() while its thread is saying


def say(msg: str) -> None:
    """One whole line to stderr: restarts and stages side by side log from threads, and a
    print's text and newline are two writes that another thread's line can fall between."""
    with _SAY:
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()


EVAL_BOUND_KEYS = ("planned_episodes", "success_min", "success_max")


def success_bounds(summary: dict, planned: int | None = None) -> dict:
    """The success rate over all `planned` episodes of an evaluation, as far as its finished
    ones (`summary["episodes"]`, `summary["success_rate"]`) bound it: every unfinished episode a
    failure (`success_min`) or a success (`success_max`). Equal when all finished."""
    done = int(summary["episodes"])
    planned = done if planned is None else int(planned)
    if planned < done:
        raise ValueError(f"planned_episodes {planned} < the {done} that finished")
    wins = int(round(float(summary["success_rate"]) * done)) if done else 0
    if not planned:
        return {"planned_episodes": 0, "success_min": None, "success_max": None}
    return {"planned_episodes": planned, "success_min": wins / planned,
            "success_max": (wins + planned - done) / planned}


ITER_KEYS = ("loss", "q_mean", "epsilon", "reward_mean", "invalid_frac") + REWARD_TERM_KEYS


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
    if v is None:
        return ""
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
        # one row per evaluation: its split, terranav_jax.metrics.episode_metrics' summary of the
        # episodes that finished, and the bounds of its success rate (EVAL_BOUND_KEYS)
        self.evals = CsvLog(stage_dir / "evals.csv",
                            ["iteration", "env_steps", "split", *METRIC_KEYS, *EXTRA_KEYS, *EVAL_BOUND_KEYS], keep)
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(stage_dir / "tb"), purge_step=(keep + 1) if keep else None)
        self.recent = deque(maxlen=100)  # training-episode successes for the progress bar
        self.episodes_total = 0

    def chunk(self, metrics: dict, first_iteration: int, grad_steps: int, wall_s: float):
        """metrics: numpy arrays (chunk, ...) of one chunk; first_iteration: its first index (1-based)."""
        n_envs = self.stage.collection.num_envs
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

    def evaluation(self, iteration: int, summary: dict, split: str = "test", planned: int | None = None):
        """One evaluation's row. `planned`: the episodes it was to run (default: those that
        finished). An evaluation decided early (selection.stop_decided) finished only some of
        them, and the first to finish are mostly the short ones, failures: its `success_rate`
        is that of the finished episodes, not an estimate of the policy's, so the row also
        gives what the whole evaluation could still have read (`success_min`, `success_max`),
        and TensorBoard gets `success_max` for it instead of `success_rate`."""
        bounds = success_bounds(summary, planned)
        row = {"iteration": iteration, "env_steps": iteration * self.stage.collection.num_envs, "split": split,
               **summary, **bounds}
        self.evals.write([{k: _fmt(v) for k, v in row.items()}])
        if self.tb is not None:
            whole = bounds["planned_episodes"] == summary["episodes"]
            for k in ("success_rate", "collision_rate", "overturn_rate", "avg_episode_reward"):
                if whole or k != "success_rate":
                    self.tb.add_scalar(f"eval_{split}/{k}", summary[k], iteration)
            if not whole:
                self.tb.add_scalar(f"eval_{split}/success_max", bounds["success_max"], iteration)
            self.tb.flush()

    @property
    def train_success(self) -> float:
        return float(np.mean(self.recent)) if self.recent else float("nan")

    def close(self):
        for log in (self.episodes, self.iterations, self.evals):
            log.close()
        if self.tb is not None:
            self.tb.close()


def describe(result: dict) -> str:
    name = result["stage"]
    if "restarts" in result:
        name += f" (restart {result['restart']} of {len(result['restarts'])} kept; times are for all)"
    elif result.get("restart") is not None:
        name += f"/restart_{result['restart']}"
    stopped = result.get("stopped_at")
    s = (f"{name}: {result['wall_s'] / 60:.1f} min wall, {result['env_steps']} env steps"
         + (f" (stop_at reached at iteration {stopped['iteration']})" if stopped else "") + ", "
         f"{result['env_steps_per_s']:.0f} env-steps/s overall"
         + (f", {result['steady_env_steps_per_s']:.0f} after the first chunk" if result.get('steady_env_steps_per_s') else ""))
    if "eval" in result:
        e = result["eval"]
        s += (f"; greedy eval over {e['episodes']} episodes: success {e['success_rate']:.1%} "
              f"(bar {result['success_bar']:.0%}), collision {e['collision_rate']:.1%}, "
              f"overturn {e['overturn_rate']:.1%}, timeout {e['timeout_rate']:.1%}"
              + (f" (stuck {e['timeout_stuck_rate']:.1%})" if "timeout_stuck_rate" in e else ""))
    return s
