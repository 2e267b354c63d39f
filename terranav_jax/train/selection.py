"""Model selection: screens before validations, the best validation parameters of a stage
(select_best), the choice among a stage's restarts, and stopping a stage at a bar (stop_at)."""

from __future__ import annotations

import math
import shutil
import threading
from pathlib import Path

from terranav_jax.train import checkpoint, files
from terranav_jax.train.config import StageConfig


def screen_passes(stage: StageConfig, best: "BestParams | None", success_rate: float) -> bool:
    """Whether a screen's success rate earns a validation: at least `screen_floor`, and within
    `screen_margin` of the best validation so far (when there is one)."""
    sel = stage.selection
    if success_rate < sel.screen_floor - 1e-9:
        return False
    return best is None or best.info is None or success_rate >= best.info["success_rate"] - sel.screen_margin - 1e-9


def should_validate(stage: StageConfig, best: "BestParams | None", screen: dict | None) -> bool:
    """Whether a full validation runs after this screen (always without screening; never after a
    screen that stopped early, decided: `fewest_successes`)."""
    if screen is None:
        return True
    if screen["episodes"] < stage.selection.screen_episodes:
        return False
    return screen_passes(stage, best, screen["success_rate"])


def fewest_successes(stage: StageConfig, best: "BestParams | None", split: str) -> int:
    """For `stop_decided`: the fewest successes out of the split's episodes with which a screen
    can still pass (split "screen": `screen_passes`) or a validation can still be kept (split
    "val": a success rate at least the best's, the mean return deciding a tie); 0 (never stop)
    with stop_decided off, or for a validation without a best so far. An evaluation stops once
    fewer successes remain possible, so the parameters kept are the same as with every episode run."""
    sel = stage.selection
    has_best = best is not None and best.info is not None
    if not sel.stop_decided or (split != "screen" and not has_best):
        return 0
    n = sel.screen_episodes if split == "screen" else sel.eval_episodes
    can_win = (lambda r: screen_passes(stage, best, r)) if split == "screen" else \
        (lambda r: r >= best.info["success_rate"])
    return next((s for s in range(n + 1) if can_win(s / n)), n + 1)


class BestParams:
    """select_best: the best validation parameters of a stage, kept atomically in <stage>/best/.

    `best.json` ({iteration, success_rate, avg_episode_reward}) is written after the orbax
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
        return float(summary["success_rate"]), float(summary["avg_episode_reward"])

    def offer(self, iteration: int, summary: dict, params) -> bool:
        """Keeps `params` when they beat the best so far; True when they did."""
        if self.info is not None and self.score(summary) <= (self.info["success_rate"], self.info["avg_episode_reward"]):
            return False
        tmp, old = self.dir.with_name("best.tmp"), self.dir.with_name("best.old")
        if tmp.exists():
            shutil.rmtree(tmp)
        checkpoint.save_tree(tmp, params)
        if self.dir.exists():  # keep the previous best until the new one is in place
            if old.exists():
                shutil.rmtree(old)
            self.dir.rename(old)
        tmp.rename(self.dir)
        self.info = {"iteration": int(iteration), "success_rate": float(summary["success_rate"]),
                     "avg_episode_reward": float(summary["avg_episode_reward"])}
        files.write_json(self.info_path, self.info)
        if old.exists():
            shutil.rmtree(old)
        return True

    def restore(self, like):
        return checkpoint.restore_tree(self.dir, like)


def best_restart(results: list[dict]) -> int:
    """The restart kept among a stage's restarts (their done.json records): the best selected
    parameters on the shared validation episodes, in BestParams' order (success rate, then mean
    return), the lower index on a tie."""
    score = [(res["selected"]["success_rate"], res["selected"]["avg_episode_reward"], -r)
             for r, res in enumerate(results)]
    return max(range(len(results)), key=lambda r: score[r])


def reaches_stop_at(stage: StageConfig, summary: dict, episodes: int) -> bool:
    """Whether a validation (`episodes` of them ran: a decided one never counts) ends the stage."""
    sel = stage.selection
    return bool(sel.stop_at) and episodes == sel.eval_episodes and summary["success_rate"] >= sel.stop_at - 1e-9


class BarStop:
    """stop_at: where a stage (all of its restarts) ends, the same whatever the threads' timing.

    After each evaluation a restart `post`s its iteration and whether its validation reached
    stop_at, then waits until every other restart has evaluated that iteration too (or ended);
    the stage stops at the first iteration at which any restart reached the bar. So no restart
    trains past the stop, and each one's run up to it depends only on its own key, as without
    stop_at. `known` is a stop iteration already decided (a resumed stage: `STOP_FILE` of a
    restart that stopped before the crash).
    """

    FILE = "stopped_at.json"  # in a restart's folder once it stops at a bar: {"iteration", "by"}

    def __init__(self, restarts, known: int | None = None, by: int | None = None):
        self._cond = threading.Condition()
        self._at = {int(r): -1 for r in restarts}  # the last iteration each restart evaluated
        self.stop, self.by = known, by  # the first iteration a validation reached the bar, and whose

    def post(self, restart: int, iteration: int, reached: bool, stop_flag=None) -> bool:
        """Restart `restart` evaluated `iteration` (its validation `reached` stop_at or not):
        True when the stage stops here (once every other restart has evaluated it as well)."""
        with self._cond:
            self._at[restart] = iteration
            if reached and (self.stop is None or iteration < self.stop or
                            (iteration == self.stop and restart < self.by)):
                self.stop, self.by = iteration, restart
            self._cond.notify_all()
            while not (stop_flag is not None and stop_flag.requested) and \
                    any(at < iteration for r, at in self._at.items() if r != restart):
                self._cond.wait(timeout=0.5)  # the timeout: to see a Ctrl-C or another restart's error
            return self.stop is not None and self.stop <= iteration

    def end(self, restart: int) -> None:
        """Restart `restart` trains no more (finished, stopped or failed): nobody waits for it."""
        with self._cond:
            self._at[restart] = math.inf
            self._cond.notify_all()
