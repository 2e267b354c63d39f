"""Dueling double DQN, end to end in JAX: `make_train(stage, net_cfg) -> train(key)`.

purejaxrl-shaped and readable top to bottom. One *iteration* is one vectorised env step
(`num_envs` env steps), and every `update_every` iterations `updates_per_iteration`
gradient steps follow (replay ratio = batch_size * updates_per_iteration /
(num_envs * update_every) samples per env step). A jitted
`chunk(state)` runs `chunk_iterations` iterations in a `lax.scan`, so the host can log,
evaluate and checkpoint between chunks; `train(key)` is `init` plus every chunk.

Choices (paper III-A-1 and Table III; see also the README):
* Q-network: the project's `QNetwork` (dueling head, LSTM over frames t-9, t-6, t-3, t).
* Exploration: epsilon-greedy over the lattice actions, with Table III's schedule read as
  eps = max(eps_min, eps_init - (eps_init - eps_min) * eps_decay * env_steps). The paper
  writes max(eps_init, ...), which never decays; we read it as max(eps_min, ...). A "step"
  is one env step (the paper ran one env), so with N envs eps falls N times per iteration.
* Replay: `replay.py` (newest frame per row, frames rebuilt at sample time, memory
  documented there). Rows VecEnv marks `valid = False` are never sampled.
* Target: y = r + gamma (1 - done) Q_target(s', a*), with a* = argmax Q_online(s') when
  `double_dqn` (else max Q_target). With `n_step` = n > 1: y = R_n + gamma^n (1 - done)
  Q_target(s_{t+n}, a*), R_n the discounted n-step return cut at the episode's end. Every `done` is terminal, timeouts included: with
  auto-reset the true final observation of a timed-out episode is not kept, and with
  gamma = 0.9 (a ~10-step horizon) against 400-step episodes the bias is negligible.
* Target network: a hard copy every `target_period` gradient steps (`target_update:
  period`, the default) or Polyak averaging with `tau` every gradient step (`polyak`).
* Loss: Huber (delta `huber_delta`) on the TD error; Adam(lr), optional global-norm clip;
  lr constant (Table III) or, with `lr_schedule: linear`, falling to `lr_end`.
* Freezing (modal separation): a boolean mask over the parameter leaves lives in the
  state; frozen leaves get zero gradients and zero updates, so they stay bit-identical.
  The mask is data, not a static argument, so every stage of one network shape shares a
  compiled program.
* Devices: with several devices (`devices="auto"`, the default, or an explicit count) the
  env batch and the replay buffer's env axis are sharded over a 'data' mesh and the rest is
  replicated (sharding.py); `chunk` is compiled with those shardings, so env stepping is
  data parallel and gradients are all-reduced. States must then come from `init_state` or
  `trainer.shard(state)` (e.g. after restoring a checkpoint).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from terranav_jax.env import EnvConfig, REWARD_PRESETS, RewardConfig, UGVEnv, make_env
from terranav_jax.env.ugv_env import FRAME_LAGS
from terranav_jax.env.vec import VecEnv
from terranav_jax.nets import NetConfig, QNetwork, dummy_observation, observation_shapes, trainable_mask
from terranav_jax.train import replay, sharding
from terranav_jax.train.config import StageConfig

# Per-env metrics reported every iteration (the host turns done & valid into episode rows).
EPISODE_KEYS = ("success", "collision", "overturn", "timeout", "out_of_bounds", "blowup",
                "episode_return", "episode_length", "travelled")
REWARD_TERM_KEYS = ("r_dis", "r_target", "r_obs", "r_col", "r_rp")


@struct.dataclass
class TrainState:
    params: Any
    target_params: Any
    opt_state: Any
    trainable: Any  # bool per parameter leaf: False = frozen
    buffer: replay.ReplayState
    env: Any  # the VecEnv's batched env State
    key: jnp.ndarray  # raw uint32 PRNG key
    iteration: jnp.ndarray  # vectorised env steps taken
    grad_steps: jnp.ndarray


def epsilon(stage: StageConfig, env_steps):
    """Table III schedule, read as max(eps_min, ...) (see the module docstring)."""
    eps = stage.eps_init - (stage.eps_init - stage.eps_min) * stage.eps_decay * env_steps.astype(jnp.float32)
    return jnp.maximum(stage.eps_min, eps)


def learning_rate(stage: StageConfig, start_rows: int = 0):
    """Adam's step size: Table III's constant lr, or with lr_schedule='linear' a linear fall
    to lr_end over the stage's gradient steps (those after learning starts)."""
    if stage.lr_schedule == "constant":
        return stage.lr
    rounds = -(-max(stage.iterations - start_rows, 1) // stage.update_every)
    return optax.linear_schedule(stage.lr, stage.lr_end, max(1, rounds * stage.updates_per_iteration))


def stage_env_config(stage: StageConfig) -> EnvConfig:
    """EnvConfig of a stage: its reward preset (Table II) and the sensors its modalities need
    (sized by the stage's resolved `sensors`, i.e. for its network; see config.resolve_sensors)."""
    reward = RewardConfig(terms=REWARD_PRESETS[stage.reward], r_goal=stage.r_goal, r_overturn=stage.r_overturn)
    sensed = tuple(m for m in stage.modalities if m != "pose")
    sensors = None
    if sensed:
        from terranav_jax.train.config import sensor_config

        sensors = sensor_config(sensed, stage.sensors)
    return EnvConfig(reward=reward, sensors=sensors, auto_reset=True)


def make_stage_env(stage: StageConfig) -> UGVEnv:
    return make_env(stage.scenario, dict(stage.scenario_overrides) or None, stage_env_config(stage))


class Trainer(NamedTuple):
    """What `make_train` returns. `trainer(key)` trains a whole stage from scratch."""

    init: Callable  # (key, params=None, trainable=None) -> TrainState   (pure)
    init_state: Callable  # (key, params=None, frozen=()) -> TrainState   (jitted init)
    chunk: Callable  # jitted: TrainState -> (TrainState, metrics of each iteration)
    train: Callable  # key -> (TrainState, metrics), init + every chunk
    loss_fn: Callable  # (params, target_params, batch) -> (loss, aux)
    update: Callable  # jitted: (params, target, opt_state, trainable, grad_steps, batch) -> ...
    tx: optax.GradientTransformation
    net: QNetwork
    env: UGVEnv
    venv: VecEnv
    stage: StageConfig
    net_cfg: NetConfig
    mesh: Any = None  # jax.sharding.Mesh over the 'data' axis, or None (one device)
    shardings: Any = None  # TrainState-shaped prefix of NamedShardings, or None
    shard: Callable = jax.device_put  # TrainState (host or device) -> placed on `shardings`

    def __call__(self, key):
        return self.train(key)


def state_shardings(mesh) -> TrainState:
    """The TrainState's shardings as a pytree prefix: env-axis leaves split over 'data'."""
    rep, env_axis, rows = sharding.replicated(mesh), sharding.env_sharding(mesh), sharding.replay_sharding(mesh)
    buffer = replay.ReplayState(frames=rows, step=rows, action=rows, reward=rows, done=rows, valid=rows, total=rep)
    return TrainState(params=rep, target_params=rep, opt_state=rep, trainable=rep, buffer=buffer, env=env_axis,
                      key=rep, iteration=rep, grad_steps=rep)


def make_train(stage: StageConfig, net_cfg: NetConfig, env: UGVEnv | None = None, devices="auto") -> Trainer:
    """devices: "auto" (shard over every device when there are several and they divide
    num_envs), None or 1 (one device), an int n or a list of devices (sharding.resolve_devices)."""
    env = env if env is not None else make_stage_env(stage)
    devs = sharding.resolve_devices(stage.num_envs, devices)
    mesh = sharding.make_mesh(devs) if devs else None
    shardings = state_shardings(mesh) if mesh is not None else None
    # the sampled batches (updates_per_iteration, batch_size, ...): split over the batch axis,
    # so the loss and gradient are computed data parallel and their means all-reduced
    batch_sharding = None
    if mesh is not None and stage.batch_size % mesh.devices.size == 0:
        batch_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, sharding.DATA))
    venv = VecEnv(env, stage.num_envs, stage.resets_per_step or None)
    net = QNetwork(net_cfg)
    if env.num_actions != net_cfg.num_actions:
        raise ValueError(f"env has {env.num_actions} actions, net_cfg.num_actions is {net_cfg.num_actions}")
    num_envs, num_actions = stage.num_envs, env.num_actions
    obs_keys = tuple(observation_shapes(net_cfg))
    lags = FRAME_LAGS
    rows = replay.capacity_rows(stage.buffer_size, num_envs)
    frame_dtype = jnp.dtype(stage.buffer_dtype)
    # Updates start once this many rows are written (2: a row and its successor).
    # (n-step returns need n successors: n + 1 rows.)
    start_rows = max(-(-stage.learning_starts // num_envs), stage.n_step + 1)

    transforms = [optax.clip_by_global_norm(stage.max_grad_norm)] if stage.max_grad_norm > 0 else []
    tx = optax.chain(*transforms, optax.adam(learning_rate(stage, start_rows)))

    def pick(obs):
        return {k: obs[k] for k in obs_keys}

    def q_values(params, obs):
        return net.apply({"params": params}, obs)

    # ------------------------------------------------------------------ init
    def placeholder_env_state(key):
        """Every env *pending* on a zero state, each with its own reset key.

        VecEnv resets pending envs through its reset slots (resets_per_step per step) and
        flags their transitions invalid until then, so the first num_envs / resets_per_step
        iterations fill the batch with fresh episodes. This keeps the env's reset out of
        `init`: the only MJX program of a stage is `chunk` (one compile, not two).
        """
        shapes = jax.eval_shape(venv.reset, key)
        state = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        info = dict(state.info)
        info["key"] = jax.random.split(key, num_envs)
        info["params"] = jax.tree.map(lambda p: jnp.broadcast_to(p, (num_envs,) + jnp.shape(p)), env.params)
        info["pending"] = jnp.ones((num_envs,), bool)
        return state.replace(info=info)

    def init(key, params=None, trainable=None) -> TrainState:
        """Fresh state. `trainable` (bool per parameter leaf, False = frozen) is data, so
        every freezing pattern shares one compiled `init` and one compiled `chunk`."""
        k_env, k_net, k_run = jax.random.split(key, 3)
        env_state = placeholder_env_state(k_env)
        if params is None:
            params = net.init(k_net, dummy_observation(net_cfg))["params"]
        if trainable is None:
            trainable = jax.tree.map(lambda _: True, params)
        trainable = jax.tree.map(lambda m: jnp.asarray(m, bool), trainable)
        example = jax.tree.map(lambda a: a[0], pick(env_state.obs))
        return TrainState(
            params=params,
            target_params=jax.tree.map(jnp.array, params),
            opt_state=tx.init(params),
            trainable=trainable,
            buffer=replay.init(example, num_envs, rows, frame_dtype),
            env=env_state,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------ loss
    def loss_fn(params, target_params, batch):
        q = q_values(params, batch["obs"])
        q_sa = jnp.take_along_axis(q, batch["action"][:, None], axis=-1)[:, 0]
        q_next_target = q_values(target_params, batch["next_obs"])
        if stage.double_dqn:
            q_next_online = q_values(jax.lax.stop_gradient(params), batch["next_obs"])
            a_star = jnp.argmax(q_next_online, axis=-1)
            q_next = jnp.take_along_axis(q_next_target, a_star[:, None], axis=-1)[:, 0]
        else:
            q_next = jnp.max(q_next_target, axis=-1)
        not_done = 1.0 - batch["done"].astype(jnp.float32)
        y = jax.lax.stop_gradient(batch["reward"] + stage.gamma ** stage.n_step * not_done * q_next)
        loss = jnp.mean(optax.huber_loss(q_sa, y, delta=stage.huber_delta))
        return loss, {"q_mean": jnp.mean(q_sa), "td_abs": jnp.mean(jnp.abs(q_sa - y))}

    def masked(tree, trainable):
        return jax.tree.map(lambda x, m: jnp.where(m, x, jnp.zeros_like(x)), tree, trainable)

    def update(params, target_params, opt_state, trainable, grad_steps, batch):
        """One gradient step and the target-network update."""
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, target_params, batch)
        grads = masked(grads, trainable)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, masked(updates, trainable))
        grad_steps = grad_steps + 1
        if stage.target_update == "polyak":
            target_params = optax.incremental_update(params, target_params, stage.tau)
        else:
            copy = grad_steps % stage.target_period == 0
            target_params = jax.tree.map(lambda p, t: jnp.where(copy, p, t), params, target_params)
        return params, target_params, opt_state, grad_steps, loss, aux

    # ------------------------------------------------------------------ one iteration
    def iteration(state: TrainState, _):
        key, k_explore, k_random, k_learn = jax.random.split(state.key, 4)
        obs = pick(state.env.obs)

        # act: epsilon-greedy over the lattice actions
        greedy = jnp.argmax(q_values(state.params, obs), axis=-1)
        eps = epsilon(stage, state.iteration * num_envs)
        explore = jax.random.uniform(k_explore, (num_envs,)) < eps
        action = jnp.where(explore, jax.random.randint(k_random, (num_envs,), 0, num_actions), greedy)

        # step the envs (auto-reset) and store the transition
        env_state = venv.step(state.env, action)
        m = env_state.metrics
        buffer = replay.add(state.buffer, obs, state.env.info["step"], action,
                            env_state.reward * stage.reward_scale, env_state.done, m["valid"])
        if mesh is not None:  # keep the env axis split inside the loop body, too
            env_state = jax.lax.with_sharding_constraint(env_state, shardings.env)
            buffer = jax.lax.with_sharding_constraint(buffer, shardings.buffer)

        # learn: updates_per_iteration gradient steps once enough rows are stored. The
        # batches are drawn here, outside the cond and the scan: passing the (large) buffer
        # into their bodies makes XLA copy it every iteration.
        keys = jax.random.split(k_learn, stage.updates_per_iteration)
        batches = jax.vmap(lambda k: replay.sample(buffer, k, stage.batch_size, lags, stage.n_step, stage.gamma))(keys)
        if batch_sharding is not None:  # data-parallel learning: each device takes a slice of
            batches = jax.lax.with_sharding_constraint(batches, batch_sharding)  # the batch

        def learn(carry):
            def one(carry, batch):
                params, target, opt_state, grad_steps = carry
                params, target, opt_state, grad_steps, loss, aux = update(
                    params, target, opt_state, state.trainable, grad_steps, batch)
                return (params, target, opt_state, grad_steps), (loss, aux["q_mean"])

            carry, (loss, q_mean) = jax.lax.scan(one, carry, batches)
            return carry, jnp.mean(loss), jnp.mean(q_mean)

        def skip(carry):
            return carry, jnp.float32(jnp.nan), jnp.float32(jnp.nan)

        ready = (buffer.total >= start_rows) & (state.iteration % stage.update_every == 0)
        carry = (state.params, state.target_params, state.opt_state, state.grad_steps)
        (params, target, opt_state, grad_steps), loss, q_mean = jax.lax.cond(ready, learn, skip, carry)

        valid = m["valid"]
        metrics = {
            "episode_done": m["episode_done"] & valid,
            **{k: m[k] for k in EPISODE_KEYS},
            "loss": loss,
            "q_mean": q_mean,
            "epsilon": eps,
            "reward_mean": jnp.sum(jnp.where(valid, env_state.reward, 0.0)) / jnp.maximum(jnp.sum(valid), 1),
            "invalid_frac": 1.0 - jnp.mean(valid.astype(jnp.float32)),
            **{k: jnp.sum(jnp.where(valid, m[k], 0.0)) / jnp.maximum(jnp.sum(valid), 1) for k in REWARD_TERM_KEYS},
        }
        new_state = TrainState(params=params, target_params=target, opt_state=opt_state,
                               trainable=state.trainable, buffer=buffer, env=env_state, key=key,
                               iteration=state.iteration + 1, grad_steps=grad_steps)
        return new_state, metrics

    traces = [0]  # per trainer (chex's counter is keyed by the definition site, shared by stages)

    def _chunk(state: TrainState):
        traces[0] += 1
        if traces[0] > 1:  # a second trace means the state's shapes/dtypes/shardings changed
            raise AssertionError(f"stage {stage.name!r}: the training chunk was traced {traces[0]} times; "
                                 "it must compile once per trainer")
        return jax.lax.scan(iteration, state, None, length=stage.chunk_iterations)

    if mesh is None:
        chunk = jax.jit(_chunk, donate_argnums=0)
        init_jit = jax.jit(init)

        def shard(state):
            return jax.device_put(state)
    else:
        # metrics come back replicated (small), so the host can read them on every process
        chunk = jax.jit(_chunk, donate_argnums=0, in_shardings=(shardings,),
                        out_shardings=(shardings, sharding.replicated(mesh)))
        init_jit = jax.jit(init, out_shardings=shardings)

        def shard(state):
            return sharding.put(state, shardings)
    update_jit = jax.jit(update)

    def init_state(key, params=None, frozen=()):
        if params is None:
            params = jax.jit(lambda k: net.init(jax.random.split(k, 3)[1], dummy_observation(net_cfg))["params"])(key)
        trainable = jax.tree.map(jnp.asarray, trainable_mask(params, tuple(frozen)))
        if mesh is not None:  # the inputs replicated on the mesh (they may sit on one device)
            key, params, trainable = sharding.put((key, params, trainable), sharding.replicated(mesh))
        return init_jit(key, params, trainable)

    def train(key):
        state = init_state(key)
        outs = []
        for _ in range(stage.iterations // stage.chunk_iterations):
            state, metrics = chunk(state)
            outs.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)

    return Trainer(init=init, init_state=init_state, chunk=chunk, train=train, loss_fn=loss_fn, update=update_jit, tx=tx, net=net,
                   env=env, venv=venv, stage=stage, net_cfg=net_cfg, mesh=mesh, shardings=shardings, shard=shard)
