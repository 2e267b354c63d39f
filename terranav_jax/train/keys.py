"""Named key streams of a run. Every stage draws from its own key, fold_in(PRNGKey(seed), index);
its test, validation and screening episodes and its restarts' training keys are fixed streams
folded from it, so the same config always meets the same episodes."""

from __future__ import annotations

import jax

from terranav_jax.train.config import RunConfig

# fold_in offsets of the streams folded from a stage's key (values fixed: changing one changes
# every run's episodes)
TEST_STREAM = 10_000
VALIDATION_STREAM = 20_000
RESTART_STREAM = 30_000  # + restart index
SCREEN_STREAM = 40_000


def stage_key(cfg: RunConfig, index: int):
    return jax.random.fold_in(jax.random.PRNGKey(cfg.seed), index)


def restart_key(cfg: RunConfig, index: int, restart: int):
    """Training key of one of a stage's `restarts`: restart 0 is the stage's own key, so a
    stage with restarts > 1 repeats its single run as restart 0."""
    key = stage_key(cfg, index)
    return key if restart == 0 else jax.random.fold_in(key, RESTART_STREAM + restart)


def eval_key(cfg: RunConfig, index: int):
    """The test episodes of a stage's final evaluation."""
    return jax.random.fold_in(stage_key(cfg, index), TEST_STREAM)


def validation_key(cfg: RunConfig, index: int):
    """The validation episodes of the evaluations during training (other worlds than the test's)."""
    return jax.random.fold_in(stage_key(cfg, index), VALIDATION_STREAM)


def screen_key(cfg: RunConfig, index: int):
    """The screening episodes of `screen_episodes` (neither validation nor test worlds)."""
    return jax.random.fold_in(stage_key(cfg, index), SCREEN_STREAM)
