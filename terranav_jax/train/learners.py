"""The trainer of a stage's `learner.algorithm`: the dueling double DQN with replay (dqn.py,
the paper's and the default) or PQN (pqn.py). Both return a `dqn.Trainer`, which run.py,
the benchmark and the tests drive the same way.

Trainers are kept (the last few, by the stage's program): tracing a training chunk with its MJX
step takes seconds, so runs in one process that differ only in their seed, their load sources,
their name or their selection (a reproduction plan's seeds) share one trainer, its compiled
programs and its evaluator. None of those keys enters `make_train`'s programs; the trainer
returned carries the stage it was asked for."""

from __future__ import annotations

import collections
import dataclasses
import threading

from terranav_jax.nets import NetConfig
from terranav_jax.train.config import StageConfig

KEEP = 4  # trainers kept: each holds its compiled programs and its env
_KEPT: collections.OrderedDict = collections.OrderedDict()
_LOCK = threading.Lock()


def program_key(stage: StageConfig, net_cfg: NetConfig, devices) -> str:
    """What a stage's trainer is built from: the stage without the keys its programs ignore."""
    same = dataclasses.replace(stage, name="", transfer=dataclasses.replace(stage.transfer, load={}),
                               selection=StageConfig().selection)
    return repr((same, net_cfg, devices))


def make_trainer(stage: StageConfig, net_cfg: NetConfig, env=None, devices="auto", keep: bool = True):
    """keep=False builds a new trainer (the benchmark times its trace and compile); so does a
    caller's own env or device list."""
    if not keep or env is not None or not isinstance(devices, (str, int, type(None))):
        return _build(stage, net_cfg, env, devices)
    key = program_key(stage, net_cfg, devices)
    with _LOCK:
        trainer = _KEPT.get(key)
        if trainer is None:
            trainer = _KEPT[key] = _build(stage, net_cfg, None, devices)
            while len(_KEPT) > KEEP:
                _KEPT.popitem(last=False)
        _KEPT.move_to_end(key)
    return trainer._replace(stage=stage)


def forget_trainers() -> None:
    """Drops the kept trainers (train/programs.py: a long process's memory maps)."""
    with _LOCK:
        _KEPT.clear()


def _build(stage, net_cfg, env, devices):
    if stage.learner.algorithm == "pqn":
        from terranav_jax.train import pqn

        return pqn.make_train(stage, net_cfg, env, devices)
    from terranav_jax.train import dqn

    return dqn.make_train(stage, net_cfg, env, devices)
