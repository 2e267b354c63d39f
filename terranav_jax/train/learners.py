"""The trainer of a stage's `learner.algorithm`: the dueling double DQN with replay (dqn.py,
the paper's and the default) or PQN (pqn.py). Both return a `dqn.Trainer`, which run.py,
the benchmark and the tests drive the same way."""

from __future__ import annotations

from terranav_jax.nets import NetConfig
from terranav_jax.train.config import StageConfig


def make_trainer(stage: StageConfig, net_cfg: NetConfig, env=None, devices="auto"):
    if stage.learner.algorithm == "pqn":
        from terranav_jax.train import pqn

        return pqn.make_train(stage, net_cfg, env, devices)
    from terranav_jax.train import dqn

    return dqn.make_train(stage, net_cfg, env, devices)
