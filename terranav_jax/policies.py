"""The policies an evaluation drives: a trained stage's greedy Q-network, or a baseline without one.

A `Policy` is what the one rollout (`terranav_jax.rollout`) needs: `apply(params, obs, key,
actions) -> q (B, A)` (argmax is taken), the observation keys it reads and the env config
(reward preset, sensors) it was trained with. `checkpoint_policy` builds one from a run or
stage folder; `baseline_policy` gives `random` (uniform over the lattice actions) or
`straight` (the action whose w is closest to ``clip(1.5 * theta, -1, 1)``, theta the goal
bearing in the vehicle frame). `variant_of` is the one mapping from a stage's modalities and
encoder to the paper's network names.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

POLICIES = ("greedy", "random", "straight")
REWARDS = ("R1", "R2", "R3", "R")
STRAIGHT_GAIN = 1.5  # w = clip(gain * theta, -1, 1)


class EvalError(ValueError):
    """A bad checkpoint, scenario or option: raised before anything is compiled."""


@dataclasses.dataclass
class Policy:
    """What the rollout needs: `apply(params, obs, key, actions) -> q (B, A)`; argmax is taken.

    `obs` is the batched observation dict of the env, `actions` the (A, 2) action table. A
    trained network's `apply` is a `frame_features.FeatureQ`, which the rollout also steps with
    a memory of per-frame features (each frame encoded once).
    """

    name: str  # greedy | random | straight
    variant: str  # the network variant (e.g. 'pose_image') or the policy's name
    apply: Callable
    params: Any = None
    obs_keys: tuple[str, ...] = ("pose",)
    env_config: Any = None  # terranav_jax.env.EnvConfig
    cache_key: Any = None  # hashable: equal keys share the compiled rollout
    checkpoint: str | None = None
    stage: str | None = None
    modalities: tuple[str, ...] = ("pose",)
    net: dict | None = None  # the NetConfig as a dict (greedy only)
    run_name: str | None = None  # the training run's config `name` (greedy only)
    train_scenario: str | None = None  # the scenario the stage trained on (greedy only)
    mirror: bool = False  # Q averaged with the mirrored world's (terranav_jax.mirror.mirrored)


def _random_q(params, obs, key, actions):
    import jax

    return jax.random.uniform(key, obs["pose"].shape[:-2] + (actions.shape[0],))


def _straight_q(params, obs, key, actions):
    import jax.numpy as jnp

    theta = obs["pose"][..., -1, 1]  # newest frame, goal bearing in the vehicle frame
    w_des = jnp.clip(STRAIGHT_GAIN * theta, -1.0, 1.0)
    return -jnp.abs(actions[:, 1] - w_des[..., None]) + 1e-3 * actions[:, 0]


def env_config_for(reward: str = "R", r_goal: float = 1000.0, sensors=None, control_dt: float | None = None):
    from terranav_jax.env import EnvConfig, RewardConfig, terms_for

    try:
        terms = terms_for(reward)
    except ValueError as e:
        raise EvalError(f"--reward: {e}") from None
    timing = {} if control_dt is None else {"control_dt": float(control_dt)}
    return EnvConfig(reward=RewardConfig(terms=terms, r_goal=r_goal), sensors=sensors,
                     auto_reset=False, **timing)


def baseline_policy(name: str, reward: str = "R", control_dt: float | None = None) -> Policy:
    """The `random` or `straight` policy (no network), with the given reward preset, acting every
    `control_dt` seconds (None: EnvConfig's default)."""
    fns = {"random": _random_q, "straight": _straight_q}
    if name not in fns:
        raise EvalError(f"--policy: {name!r} needs no checkpoint only for {sorted(fns)}")
    env_config = env_config_for(reward, control_dt=control_dt)
    return Policy(name=name, variant=name, apply=fns[name], env_config=env_config,
                  cache_key=("baseline", name, env_config.control_dt))


def variant_of(modalities, image_encoder: str = "difenet", use_lstm: bool = True) -> str:
    """The paper's network names (terranav_jax.nets.VARIANTS keys) from a stage's settings.

    The one place this mapping lives: `variant_name` (a NetConfig) and the report's run reader
    (`terranav_jax.report.runs`, a stage's plain YAML) both use it."""
    mods = tuple(m for m in ("pose", "image", "point", "laser", "rgb") if m in set(modalities))
    if "laser" in mods:
        return "laser_only"
    if "rgb" in mods:
        return "rgb_only"
    if mods == ("pose",):
        return "pose"
    if mods == ("pose", "image"):
        if image_encoder != "difenet":
            return image_encoder
        return "pose_image" if use_lstm else "difenet_no_lstm"
    return "_".join(mods)


def variant_name(net_cfg) -> str:
    """The paper's name for a network config (see terranav_jax.nets.VARIANTS)."""
    return variant_of(net_cfg.modalities, net_cfg.image_encoder, net_cfg.use_lstm)


def find_stage(checkpoint: str | os.PathLike, stage: str | None):
    """(run_dir, stage_name, stage_dir) of a run folder or a stage folder."""
    path = Path(checkpoint)
    if not path.exists():
        raise EvalError(f"--checkpoint: {str(path)!r} does not exist (expected a run folder runs/<name>-<time>/ "
                        f"or a stage folder runs/<run>/<stage>/)")
    if (path / "checkpoints").is_dir():
        if stage is not None and stage != path.name:
            raise EvalError(f"--stage {stage!r}: {str(path)!r} is the stage folder {path.name!r}")
        run_dir, name = path.parent, path.name
    elif (path / "config.yaml").exists():
        run_dir = path
        name = stage
    else:
        raise EvalError(f"--checkpoint: {str(path)!r} is neither a run folder (with config.yaml) nor a stage "
                        f"folder (with checkpoints/)")
    if not (run_dir / "config.yaml").exists():
        raise EvalError(f"--checkpoint: {str(run_dir)!r} has no config.yaml (the stage's network is unknown)")
    from terranav_jax.train.config import ConfigError
    from terranav_jax.train.rundir import open_run

    try:
        run = open_run(run_dir)
    except ConfigError as e:
        raise EvalError(f"--checkpoint: {e}") from None
    cfg = run.config
    names = [s.name for s in cfg.stages]
    if name is None:
        with_ckpt = [n for n in names if run.stage(n).has_checkpoint]
        if not with_ckpt:
            raise EvalError(f"--checkpoint: no stage of {str(run_dir)!r} has a checkpoint yet (stages: "
                            f"{', '.join(names)})")
        name = with_ckpt[-1]
    if name not in names:
        raise EvalError(f"--stage: {name!r} is not a stage of {str(run_dir)!r} (stages: {', '.join(names)})")
    if not run.stage(name).has_checkpoint:
        raise EvalError(f"--checkpoint: stage {name!r} of {str(run_dir)!r} has no checkpoint "
                        f"({run_dir / name / 'checkpoints'} is missing or empty)")
    return cfg, cfg.stages[names.index(name)], run_dir / name


def later_stages_without_checkpoint(checkpoint, stage: str) -> list[str]:
    """The stages after `stage` in a run folder's config that have no checkpoint: what a run
    folder's default (its last stage with a checkpoint) passed over. [] for a stage folder."""
    path = Path(checkpoint)
    if (path / "checkpoints").is_dir() or not (path / "config.yaml").exists():
        return []
    cfg, _, _ = find_stage(path, stage)
    from terranav_jax.train.rundir import open_run

    run = open_run(path)
    names = [s.name for s in cfg.stages]
    return [n for n in names[names.index(stage) + 1:] if not run.stage(n).has_checkpoint]


def checkpoint_policy(checkpoint, stage: str | None = None, reward: str | None = None,
                      r_goal: float | None = None) -> Policy:
    """The greedy policy of a trained stage: its network, parameters and env config.

    The env config is the stage's (reward preset, sensors), with `reward` / `r_goal`
    overriding it when given, and `auto_reset=False`.
    """
    cfg, st, stage_dir = find_stage(checkpoint, stage)
    from terranav_jax.nets import QNetwork, observation_shapes
    from terranav_jax.train import checkpoint as ckpt_lib
    from terranav_jax.train.config import ConfigError
    from terranav_jax.train.resolve import net_config
    from terranav_jax.train.dqn import stage_env_config

    try:
        net_cfg = net_config(cfg, st)
        env_cfg = stage_env_config(st)
    except (ConfigError, KeyError, ValueError) as e:
        raise EvalError(f"--checkpoint {checkpoint}: stage {st.name!r}: {e}") from None
    if reward is not None or r_goal is not None:
        env_cfg = dataclasses.replace(env_cfg, reward=env_config_for(
            reward or st.task.reward, r_goal if r_goal is not None else st.task.r_goal).reward)
    env_cfg = dataclasses.replace(env_cfg, auto_reset=False)
    try:
        params = ckpt_lib.load_params(stage_dir)
    except (ckpt_lib.CheckpointError, FileNotFoundError, ValueError, KeyError) as e:
        raise EvalError(f"--checkpoint {checkpoint}: cannot read the parameters of {stage_dir}: {e}") from None
    from terranav_jax.frame_features import FeatureQ

    net = QNetwork(net_cfg)
    keys = tuple(observation_shapes(net_cfg))
    greedy = FeatureQ(net)  # Q of the raw stacks; the rollout encodes each frame once (its memory path)

    return Policy(name="greedy", variant=variant_name(net_cfg), apply=greedy, params=params, obs_keys=keys,
                  env_config=env_cfg, cache_key=("greedy", net_cfg), checkpoint=str(stage_dir), stage=st.name,
                  modalities=tuple(net_cfg.modalities), net=dataclasses.asdict(net_cfg), run_name=cfg.name,
                  train_scenario=st.task.scenario)
