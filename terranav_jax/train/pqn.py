"""PQN, vectorised Q-learning without replay or target network: `make_train(stage, net_cfg)`.

The second `learner.algorithm` (`pqn`; the default, the paper's, is the dueling double DQN
of dqn.py). After Gallici et al., "Simplifying Deep Temporal Difference Learning" (2024), whose
public reference is purejaxql's pqn_*.py; written for this project's network, env and runner.

* One *iteration* is one vectorised env step, as in dqn.py, so the runner, logs, checkpoints,
  screens and validations are the same. Every `rollout_length` iterations T the T x num_envs
  transitions just collected are learnt from, then dropped: `epochs` passes, each a random
  split into `minibatches` gradient steps. No replay buffer, no target network.
* Targets: lambda-returns over the rollout (`lambda_returns`), bootstrapped with
  max_a Q(s_{t+1}, a) of the parameters that acted (computed while acting, so free), and
  after the last step with the Q of the observation that follows the rollout. Every `done`
  cuts the return (timeouts included, as in dqn.py).
* Loss: Huber (`huber_delta`) on Q(s, a) - G over the valid transitions of a minibatch (rows
  that VecEnv marks `valid = False` do not count); Adam(lr), optional global-norm clip.
  Table III's reward scale, gamma and epsilon schedule (per env step) are shared with dqn.py.
* LayerNorm in the policy (`net.layer_norm: true`) is what PQN relies on for stability
  without a target network; this trainer does not force it (the config does).
* Frozen modules are static, as in dqn.py (dqn.split_params): the gradient and the
  optimiser see only the trainable modules; a frozen encoder's features are computed once
  per frame by the actor (the same feature history) and the rollout keeps the features, so
  learning runs only the trainable modules. Trainable modules' raw inputs (as the actor read
  them) are kept for the rollout's gradient steps.
* Not supported here: `learning_starts` (learning starts with the first rollout), n-step
  returns and double DQN (the lambda-return replaces both), several devices (one device).

Keys a run fixes: the same key gives the same run. Chunks must be whole rollouts
(`collection.chunk_iterations` a multiple of `rollout_length`; validate.py checks it).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from terranav_jax.env.ugv_env import HISTORY
from terranav_jax.env.vec import VecEnv, VecState
from terranav_jax.nets import STACKED, NetConfig, QNetwork, dummy_observation, feature_shapes
from terranav_jax.nets.qnet import OBS_KEY
from terranav_jax.train.config import StageConfig
from terranav_jax import xla_options
from terranav_jax.frame_features import push_features
from terranav_jax.train.dqn import (Trainer, epsilon, fresh_params, make_stage_env, split_calls, split_params,
                                    step_metrics, whole_stage)


@struct.dataclass
class PQNState:
    params: Any  # the trainable modules
    frozen: Any  # the frozen modules
    opt_state: Any
    env: VecState
    features: dict  # frozen stacked encoders: module -> (num_envs, HISTORY, F) frame features
    key: jnp.ndarray  # raw uint32 PRNG key
    iteration: jnp.ndarray  # vectorised env steps taken
    grad_steps: jnp.ndarray

    def full_params(self) -> dict:
        return {**self.frozen, **self.params}


def lambda_returns(reward, done, next_q, gamma: float, lam: float):
    """Lambda-returns of a rollout, every argument (T, ...): reward r_t and done d_t of step t,
    next_q[t] = max_a Q(s_{t+1}, a). G_t = r_t + gamma (1 - d_t) ((1 - lam) next_q[t] + lam G_{t+1}),
    with G_{T-1} = r + gamma (1 - d) next_q[T-1]: lam = 0 gives one-step targets, lam = 1 the
    discounted return to the episode's end (bootstrapped after the rollout's last step)."""
    not_done = 1.0 - done.astype(jnp.float32)

    def back(g_next, x):
        r, nd, q = x
        g = r + gamma * nd * ((1.0 - lam) * q + lam * g_next)
        return g, g

    _, g = jax.lax.scan(back, next_q[-1], (reward, not_done, next_q), reverse=True)
    return g


def make_train(stage: StageConfig, net_cfg: NetConfig, env=None, devices=None) -> Trainer:
    """The PQN trainer of a stage (one device; `devices` other than None/1 is refused)."""
    if devices not in (None, 1, "auto"):
        raise ValueError("learner.algorithm 'pqn' runs on one device")
    env = env if env is not None else make_stage_env(stage)
    col, learner = stage.collection, stage.learner
    venv = VecEnv(env, col.num_envs, col.resets_per_step or None)
    net = QNetwork(net_cfg)
    if env.num_actions != net_cfg.num_actions:
        raise ValueError(f"env has {env.num_actions} actions, net_cfg.num_actions is {net_cfg.num_actions}")
    num_envs, num_actions = col.num_envs, env.num_actions
    T = learner.rollout_length
    samples = T * num_envs
    if col.chunk_iterations % T or samples % learner.minibatches:
        raise ValueError(f"chunk_iterations ({col.chunk_iterations}) must be a multiple of rollout_length ({T}) "
                         f"and rollout_length x num_envs ({samples}) of minibatches ({learner.minibatches})")
    modules = net_cfg.modalities
    frozen = tuple(m for m in ("pose", "image", "point", "laser", "rgb", "policy") if m in stage.transfer.freeze)
    cached = tuple(m for m in modules if m in frozen)
    feat_shape = feature_shapes(net_cfg)
    transforms = [optax.clip_by_global_norm(learner.max_grad_norm)] if learner.max_grad_norm > 0 else []
    tx = optax.chain(*transforms, optax.adam(learner.lr))

    encode, head = split_calls(net)

    def init(key, params=None) -> PQNState:
        k_env, k_net, k_run = jax.random.split(key, 3)
        if params is None:
            params = net.init(k_net, dummy_observation(net_cfg))["params"]
        trainable, frozen_params = split_params(params, frozen)
        features = {m: jnp.zeros((num_envs, HISTORY, feat_shape[m][-1]), jnp.float32) for m in cached if m in STACKED}
        return PQNState(params=trainable, frozen=frozen_params, opt_state=tx.init(trainable), env=venv.init(k_env),
                        features=features, key=k_run, iteration=jnp.zeros((), jnp.int32),
                        grad_steps=jnp.zeros((), jnp.int32))

    def observe(state: PQNState):
        """(what the learner keeps of the current observations: frozen modules' features,
        the others' raw inputs as the actor reads them; the actor's features; the feature
        history), each frozen encoder reading only the newest frame (as in dqn.py)."""
        obs, step = state.env.env.obs, state.env.env.info["step"]
        kept, feats, history = {}, {}, dict(state.features)
        for m in modules:
            x = obs[OBS_KEY[m]]
            if m not in cached:
                kept[m] = x[:, -net_cfg.frames_used:] if m in STACKED else x
                feats[m] = encode(state.params, state.frozen, m, kept[m])
                continue
            f = encode(state.params, state.frozen, m, x[:, -1] if m in STACKED else x)
            if m in STACKED:
                history[m], f = push_features(history[m], f, step)
            kept[m] = f
            feats[m] = f
        return kept, feats, history

    def features_of(params, frozen_params, kept):
        return {m: kept[m] if m in cached else encode(params, frozen_params, m, kept[m]) for m in modules}

    def loss_fn(params, frozen_params, batch):
        q = head(params, frozen_params, features_of(params, frozen_params, batch["obs"]))
        q_sa = jnp.take_along_axis(q, batch["action"][:, None], axis=-1)[:, 0]
        w = batch["valid"].astype(jnp.float32)
        loss = jnp.sum(w * optax.huber_loss(q_sa, batch["target"], delta=learner.huber_delta)) / jnp.maximum(
            jnp.sum(w), 1.0)
        return loss, {"q_mean": jnp.sum(w * q_sa) / jnp.maximum(jnp.sum(w), 1.0)}

    def update(params, opt_state, frozen_params, grad_steps, batch):
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, frozen_params, batch)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, grad_steps + 1, loss, aux

    def act(state: PQNState, _):
        key, k_explore, k_random = jax.random.split(state.key, 3)
        kept, feats, history = observe(state)
        q = head(state.params, state.frozen, feats)
        eps = epsilon(stage, state.iteration * num_envs)
        explore = jax.random.uniform(k_explore, (num_envs,)) < eps
        action = jnp.where(explore, jax.random.randint(k_random, (num_envs,), 0, num_actions), jnp.argmax(q, -1))
        env_state = venv.step(state.env, action)
        m = env_state.env.metrics
        valid, reward = m["valid"], env_state.env.reward
        step = {"obs": kept, "action": action, "reward": reward * learner.reward_scale, "done": env_state.env.done,
                "valid": valid, "q_max": jnp.max(q, -1)}
        metrics = step_metrics(m, reward, eps)
        new = state.replace(env=env_state, features=history, key=key, iteration=state.iteration + 1)
        return new, (step, metrics)

    def rollout(state: PQNState, _):
        """T iterations of acting, then the rollout's gradient steps."""
        state, (steps, metrics) = jax.lax.scan(act, state, None, length=T)
        _, feats, _ = observe(state)
        q_last = jnp.max(head(state.params, state.frozen, feats), -1)
        next_q = jnp.concatenate([steps["q_max"][1:], q_last[None]], axis=0)
        target = lambda_returns(steps["reward"], steps["done"], next_q, learner.gamma, learner.td_lambda)
        flat = jax.tree.map(lambda x: x.reshape((samples,) + x.shape[2:]),
                            {"obs": steps["obs"], "action": steps["action"], "valid": steps["valid"], "target": target})
        key, k_perm = jax.random.split(state.key)
        perms = jax.vmap(lambda k: jax.random.permutation(k, samples))(jax.random.split(k_perm, learner.epochs))
        order = perms.reshape(learner.epochs * learner.minibatches, samples // learner.minibatches)

        def one(carry, idx):
            params, opt_state, grad_steps = carry
            batch = jax.tree.map(lambda x: x[idx], flat)
            params, opt_state, grad_steps, loss, aux = update(params, opt_state, state.frozen, grad_steps, batch)
            return (params, opt_state, grad_steps), (loss, aux["q_mean"])

        (params, opt_state, grad_steps), (loss, q_mean) = jax.lax.scan(
            one, (state.params, state.opt_state, state.grad_steps), order)
        last = jnp.arange(T) == T - 1  # the rollout's learning is logged at its last iteration
        metrics = {**metrics, "updated": last, "loss": jnp.where(last, jnp.mean(loss), jnp.nan),
                   "q_mean": jnp.where(last, jnp.mean(q_mean), jnp.nan)}
        state = state.replace(params=params, opt_state=opt_state, grad_steps=grad_steps, key=key)
        return state, metrics

    traces = [0]

    def _chunk(state: PQNState):
        traces[0] += 1
        if traces[0] > 1:
            raise AssertionError(f"stage {stage.name!r}: the training chunk was traced {traces[0]} times; "
                                 "it must compile once per trainer")
        state, metrics = jax.lax.scan(rollout, state, None, length=col.chunk_iterations // T)
        return state, jax.tree.map(lambda x: x.reshape((col.chunk_iterations,) + x.shape[2:]), metrics)

    chunk = xla_options.jit(_chunk, donate_argnums=0)
    init_jit = jax.jit(init)
    update_jit = jax.jit(update)

    def init_state(key, params=None):
        return init_jit(key, params if params is not None else fresh_params(net, net_cfg, key))

    return Trainer(init=init, init_state=init_state, chunk=chunk, train=whole_stage(stage, init_state, chunk),
                   loss_fn=loss_fn, update=update_jit,
                   tx=tx, net=net, env=env, venv=venv, stage=stage, net_cfg=net_cfg, observe=jax.jit(observe),
                   frozen=frozen, cached=cached, shard=jax.device_put,
                   with_params=lambda state, trainable: state.replace(params=trainable))
