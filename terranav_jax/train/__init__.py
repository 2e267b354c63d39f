"""Dueling-DQN training with the curriculum and modal-separation protocol (Table II).

    python -m terranav_jax.train [--config FILE] [--resume RUN_DIR] [key=value ...]

`make_train(stage, net_cfg) -> train(key)` (dqn.py) is the jitted trainer (pqn.py the second
learner; `learners.make_trainer` picks a stage's `learner.algorithm`); `run.py` is the
host loop (stages, logs, checkpoints); `evaluate_policy` (evaluate.py) is the greedy
evaluation the `evaluate` CLI reuses.
"""

from terranav_jax.train.config import ConfigError, RunConfig, StageConfig, load_config
from terranav_jax.train.evaluate import evaluate_policy, evaluator
from terranav_jax.train.resolve import net_config

__all__ = ["ConfigError", "RunConfig", "StageConfig", "load_config", "net_config", "evaluate_policy",
           "evaluator", "make_train", "make_trainer", "Trainer", "TrainState"]


def __getattr__(name):  # lazy: importing the config does not import the env and the nets
    if name == "make_trainer":
        from terranav_jax.train.learners import make_trainer

        return make_trainer
    if name in ("make_train", "Trainer", "TrainState"):
        from terranav_jax.train import dqn

        return getattr(dqn, name)
    raise AttributeError(name)
