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
* Frozen modules (modal separation, Table II) are static per stage: the state keeps them
  apart (`TrainState.frozen`), the optimiser, the target network and the gradient see only
  the trainable modules, so a frozen encoder costs its forward pass and nothing else, and
  its parameters stay bit-identical.
* Frozen encoders' features are computed once per frame: the actor encodes only the newest
  frame of each env and keeps a 10-frame history of features (`TrainState.features`, indexed
  exactly as the env's frame history), and the replay stores features instead of raw frames
  (64 floats instead of a 50 x 50 depth image), so the learner runs only the trainable
  modules. Trainable stacked encoders (pose, image) encode each distinct frame of a sample
  once: with n-step returns whose n divides the frame lags, the next observation's shared
  frames reuse the observation's features (`replay.frame_plan`).
* Mirrored transitions (`mirror` = p > 0, our addition): each sampled transition is replaced
  by its left-right mirror image with probability p (terranav_jax/mirror.py); frozen encoders
  also encode the mirrored newest frame, and the replay keeps those features beside the others.
* Target: y = r + gamma (1 - done) Q_target(s', a*), with a* = argmax Q_online(s') when
  `double_dqn` (else max Q_target). With `n_step` = n > 1: y = R_n + gamma^n (1 - done)
  Q_target(s_{t+n}, a*), R_n the discounted n-step return cut at the episode's end. Every
  `done` is terminal, timeouts included: with
  auto-reset the true final observation of a timed-out episode is not kept, and with
  gamma = 0.9 (a ~10-step horizon) against 400-step episodes the bias is negligible.
* Target network: a hard copy every `target_period` gradient steps (`target_update:
  period`, the default) or Polyak averaging with `tau` every gradient step (`polyak`).
* Loss: Huber (delta `huber_delta`) on the TD error; Adam(lr), optional global-norm clip;
  lr constant (Table III) or, with `lr_schedule: linear`, falling to `lr_end`.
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

from terranav_jax.env import EnvConfig, RewardConfig, UGVEnv, make_env, terms_for
from terranav_jax.env.ugv_env import FRAME_LAGS, HISTORY
from terranav_jax.env.vec import VecEnv, VecState
from terranav_jax.frame_features import push_features
from terranav_jax.mirror import MIRROR_SUFFIX, mirror_module_input, mirror_permutation, mirror_transitions
from terranav_jax.nets import STACKED, NetConfig, QNetwork, dummy_observation, feature_shapes
from terranav_jax.nets.qnet import OBS_KEY
from terranav_jax.train import replay, sharding
from terranav_jax.train.config import StageConfig
from terranav_jax import xla_options

# Per-env metrics reported every iteration (the host turns done & valid into episode rows).
EPISODE_KEYS = ("success", "collision", "overturn", "timeout", "out_of_bounds", "blowup",
                "episode_return", "episode_length", "travelled")
REWARD_TERM_KEYS = ("r_dis", "r_target", "r_obs", "r_col", "r_rp")


@struct.dataclass
class TrainState:
    params: Any  # the trainable modules (online network)
    target_params: Any  # the trainable modules (target network)
    frozen: Any  # the frozen modules, shared by the online and the target network
    opt_state: Any
    buffer: replay.ReplayState
    env: VecState
    features: dict  # frozen stacked encoders: module -> (num_envs, HISTORY, F) frame features
    key: jnp.ndarray  # raw uint32 PRNG key
    iteration: jnp.ndarray  # vectorised env steps taken
    grad_steps: jnp.ndarray

    def full_params(self) -> dict:
        """Every module's online parameters (what checkpoints hold and later stages load)."""
        return {**self.frozen, **self.params}


def split_params(params: dict, frozen: tuple[str, ...]) -> tuple[dict, dict]:
    """(trainable modules, frozen modules) of a full parameter dict."""
    return ({k: v for k, v in params.items() if k not in frozen}, {k: v for k, v in params.items() if k in frozen})


def replay_row(net_cfg: NetConfig, frozen, buffer_dtype="float16", mirror: bool = False) -> tuple[dict, dict]:
    """(one row's arrays as ShapeDtypeStruct-like numpy zeros, storage dtypes) of the replay:
    per module, its features when frozen (float32), else its raw newest frame (pose float32,
    the others in `buffer_dtype`); with `mirror`, also each frozen module's features of the
    mirrored frame (`<module>~mirror`). validate.validate sizes the buffer with it."""
    import numpy as np

    raw = {"pose": (net_cfg.pose_dim,), "image": tuple(net_cfg.image_size), "point": (net_cfg.num_points, 3),
           "laser": (net_cfg.num_beams,), "rgb": tuple(net_cfg.image_size) + (3,)}
    feats = feature_shapes(net_cfg)
    row, dtypes = {}, {}
    for m in net_cfg.modalities:
        if m in frozen:
            row[m], dtypes[m] = np.zeros(feats[m][-1:], np.float32), jnp.float32
            if mirror:
                row[m + MIRROR_SUFFIX], dtypes[m + MIRROR_SUFFIX] = row[m], jnp.float32
        else:
            row[m], dtypes[m] = np.zeros(raw[m], np.float32), (jnp.float32 if m == "pose" else jnp.dtype(buffer_dtype))
    return row, dtypes


def split_calls(net: QNetwork):
    """(encode, head) of the network on split parameters: encode(trainable, frozen, module, x)
    is one module's features, head(trainable, frozen, features) the Q-values."""

    def variables(params, frozen_params):
        return {"params": {**frozen_params, **params}}

    def encode(params, frozen_params, module, x):
        return net.apply(variables(params, frozen_params), module, x, method=QNetwork.encode)

    def head(params, frozen_params, features):
        return net.apply(variables(params, frozen_params), features, method=QNetwork.head)

    return encode, head


def step_metrics(m: dict, reward, eps) -> dict:
    """An iteration's metrics from the envs' step metrics `m` (per env, `valid` among them):
    what the host logs (episodes from episode_done & valid; means over the valid envs)."""
    valid = m["valid"]
    n_valid = jnp.maximum(jnp.sum(valid), 1)
    return {
        "episode_done": m["episode_done"] & valid,
        **{k: m[k] for k in EPISODE_KEYS},
        "epsilon": eps,
        "reward_mean": jnp.sum(jnp.where(valid, reward, 0.0)) / n_valid,
        "invalid_frac": 1.0 - jnp.mean(valid.astype(jnp.float32)),
        **{k: jnp.sum(jnp.where(valid, m[k], 0.0)) / n_valid for k in REWARD_TERM_KEYS},
    }


def epsilon(stage: StageConfig, env_steps):
    """Table III schedule, read as max(eps_min, ...) (see the module docstring)."""
    c = stage.collection
    eps = c.eps_init - (c.eps_init - c.eps_min) * c.eps_decay * env_steps.astype(jnp.float32)
    return jnp.maximum(c.eps_min, eps)


def learning_rate(stage: StageConfig, start_rows: int = 0):
    """Adam's step size: Table III's constant lr, or with lr_schedule='linear' a linear fall
    to lr_end over the stage's gradient steps (those after learning starts)."""
    learner = stage.learner
    if learner.lr_schedule == "constant":
        return learner.lr
    rounds = -(-max(stage.collection.iterations - start_rows, 1) // learner.update_every)
    return optax.linear_schedule(learner.lr, learner.lr_end, max(1, rounds * learner.updates_per_iteration))


def stage_env_config(stage: StageConfig) -> EnvConfig:
    """EnvConfig of a stage: its reward preset (Table II) and the sensors its modalities need
    (sized by the stage's resolved `sensors`, i.e. for its network; see resolve.resolve_sensors)."""
    task = stage.task
    reward = RewardConfig(terms=terms_for(task.reward), r_goal=task.r_goal, r_overturn=task.r_overturn,
                          r_pit=task.r_pit, pit_far=task.pit_far)
    sensed = tuple(m for m in stage.task.modalities if m != "pose")
    sensors = None
    if sensed:
        from terranav_jax.train.resolve import sensor_config

        sensors = sensor_config(sensed, stage.sensors)
    return EnvConfig(reward=reward, sensors=sensors, auto_reset=True, wheel_contact=stage.task.wheel_contact,
                     lattice_reading=stage.task.lattice_reading, goal_range=stage.task.goal_range,
                     control_dt=stage.task.control_dt)


def make_stage_env(stage: StageConfig) -> UGVEnv:
    return make_env(stage.task.scenario, dict(stage.task.scenario_overrides) or None, stage_env_config(stage))


class Trainer(NamedTuple):
    """What `make_train` returns. `trainer(key)` trains a whole stage from scratch."""

    init: Callable  # (key, params=None) -> TrainState   (pure; params: every module)
    init_state: Callable  # (key, params=None) -> TrainState   (jitted init)
    chunk: Callable  # jitted: TrainState -> (TrainState, metrics of each iteration)
    train: Callable  # key -> (TrainState, metrics), init + every chunk
    loss_fn: Callable  # (params, target_params, frozen, batch) -> (loss, aux)
    update: Callable  # jitted: (params, target, opt_state, frozen, grad_steps, batch) -> ...
    tx: optax.GradientTransformation
    net: QNetwork
    env: UGVEnv
    venv: VecEnv
    stage: StageConfig
    net_cfg: NetConfig
    observe: Callable = None  # TrainState -> (actor features, replay row, feature history)
    frozen: tuple = ()  # the stage's frozen modules
    cached: tuple = ()  # the frozen encoders whose features the actor and the replay keep
    mesh: Any = None  # jax.sharding.Mesh over the 'data' axis, or None (one device)
    shardings: Any = None  # TrainState-shaped prefix of NamedShardings, or None
    shard: Callable = jax.device_put  # TrainState (host or device) -> placed on `shardings`
    with_params: Callable = None  # (state, trainable modules) -> state acting and learning with them

    def __call__(self, key):
        return self.train(key)


def make_train(stage: StageConfig, net_cfg: NetConfig, env: UGVEnv | None = None, devices="auto") -> Trainer:
    """devices: "auto" (shard over every device when there are several and they divide
    num_envs), None or 1 (one device), an int n or a list of devices (sharding.resolve_devices)."""
    env = env if env is not None else make_stage_env(stage)
    devs = sharding.resolve_devices(stage.collection.num_envs, devices)
    mesh = sharding.make_mesh(devs) if devs else None
    # the sampled batches (updates_per_iteration, batch_size, ...): split over the batch axis,
    # so the loss and gradient are computed data parallel and their means all-reduced
    batch_sharding = None
    if mesh is not None and stage.learner.batch_size % mesh.devices.size == 0:
        batch_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, sharding.DATA))
    venv = VecEnv(env, stage.collection.num_envs, stage.collection.resets_per_step or None)
    net = QNetwork(net_cfg)
    if env.num_actions != net_cfg.num_actions:
        raise ValueError(f"env has {env.num_actions} actions, net_cfg.num_actions is {net_cfg.num_actions}")
    num_envs, num_actions = stage.collection.num_envs, env.num_actions
    modules = net_cfg.modalities  # encoders, canonical order
    frozen = tuple(m for m in ("pose", "image", "point", "laser", "rgb", "policy") if m in stage.transfer.freeze)
    cached = tuple(m for m in modules if m in frozen)  # frozen encoders: features, not raw frames
    stacked = tuple(m for m in modules if m in STACKED)
    mirror = stage.learner.mirror > 0  # mirrored transitions (the module docstring)
    if mirror:
        stacked += tuple(m + MIRROR_SUFFIX for m in cached if m in STACKED)
        mirror_perm = jnp.asarray(mirror_permutation(env.actions))
    feat_shape = feature_shapes(net_cfg)
    lags = FRAME_LAGS
    rows = replay.capacity_rows(stage.replay.buffer_size, num_envs)
    # Updates start once this many rows are written (2: a row and its successor).
    # (n-step returns need n successors: n + 1 rows.)
    start_rows = max(-(-stage.learner.learning_starts // num_envs), stage.learner.n_step + 1)

    transforms = [optax.clip_by_global_norm(stage.learner.max_grad_norm)] if stage.learner.max_grad_norm > 0 else []
    tx = optax.chain(*transforms, optax.adam(learning_rate(stage, start_rows)))

    encode, head = split_calls(net)

    # ------------------------------------------------------------------ what a row stores
    def newest(obs, module):
        """The newest frame (stacked modules) or the current value of a module's raw input."""
        x = obs[OBS_KEY[module]]
        return x[:, -1] if module in STACKED else x

    # ------------------------------------------------------------------ init
    def init(key, params=None) -> TrainState:
        """Fresh state; `params` holds every module (split here into trainable and frozen)."""
        k_env, k_net, k_run = jax.random.split(key, 3)
        env_state = venv.init(k_env)
        if params is None:
            params = net.init(k_net, dummy_observation(net_cfg))["params"]
        trainable, frozen_params = split_params(params, frozen)
        row, dtypes = replay_row(net_cfg, cached, stage.replay.buffer_dtype, mirror)
        features = {m: jnp.zeros((num_envs, HISTORY, feat_shape[m][-1]), jnp.float32) for m in cached if m in STACKED}
        return TrainState(
            params=trainable,
            target_params=jax.tree.map(jnp.array, trainable),
            frozen=frozen_params,
            opt_state=tx.init(trainable),
            buffer=replay.init(row, num_envs, rows, stacked, dtypes),
            env=env_state,
            features=features,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------ loss
    def batch_features(params, frozen_params, obs, shared=None):
        """Every module's features of a sampled batch: cached modules' are stored features;
        the others are encoded from raw frames. `shared`: features of the observation whose
        frames the next observation shares (replay.frame_plan), reused instead of re-encoded."""
        out = {}
        plan = replay.frame_plan(lags, stage.learner.n_step)
        for m in modules:
            if m in cached:
                out[m] = obs[m]
            elif m in STACKED and shared is not None:
                new = [j for j, i in enumerate(plan) if i is None]
                fresh = encode(params, frozen_params, m, obs[m][:, jnp.asarray(new, jnp.int32)]) if new else None
                frames = [shared[m][:, plan[j]] if plan[j] is not None else fresh[:, new.index(j)]
                          for j in range(len(lags))]
                out[m] = jnp.stack(frames, axis=1)
            else:
                out[m] = encode(params, frozen_params, m, obs[m])
        return out

    def loss_fn(params, target_params, frozen_params, batch):
        f_obs = batch_features(params, frozen_params, batch["obs"])
        q = head(params, frozen_params, f_obs)
        q_sa = jnp.take_along_axis(q, batch["action"][:, None], axis=-1)[:, 0]
        q_next_target = head(target_params, frozen_params, batch_features(target_params, frozen_params,
                                                                          batch["next_obs"]))
        if stage.learner.double_dqn:
            online = jax.lax.stop_gradient(params)
            f_next = batch_features(online, frozen_params, batch["next_obs"], shared=jax.lax.stop_gradient(f_obs))
            a_star = jnp.argmax(head(online, frozen_params, f_next), axis=-1)
            q_next = jnp.take_along_axis(q_next_target, a_star[:, None], axis=-1)[:, 0]
        else:
            q_next = jnp.max(q_next_target, axis=-1)
        not_done = 1.0 - batch["done"].astype(jnp.float32)
        y = jax.lax.stop_gradient(batch["reward"] + stage.learner.gamma ** stage.learner.n_step * not_done * q_next)
        loss = jnp.mean(optax.huber_loss(q_sa, y, delta=stage.learner.huber_delta))
        return loss, {"q_mean": jnp.mean(q_sa), "td_abs": jnp.mean(jnp.abs(q_sa - y))}

    def update(params, target_params, opt_state, frozen_params, grad_steps, batch):
        """One gradient step on the trainable modules and the target-network update."""
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, target_params, frozen_params, batch)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        grad_steps = grad_steps + 1
        if stage.learner.target_update == "polyak":
            target_params = optax.incremental_update(params, target_params, stage.learner.tau)
        else:
            copy = grad_steps % stage.learner.target_period == 0
            target_params = jax.tree.map(lambda p, t: jnp.where(copy, p, t), params, target_params)
        return params, target_params, opt_state, grad_steps, loss, aux

    # ------------------------------------------------------------------ acting
    def observe(state: TrainState):
        """(features of the current observations for the actor, the replay row, the updated
        feature history): each frozen encoder reads only the newest frame."""
        obs, step = state.env.env.obs, state.env.env.info["step"]
        feats, row, history = {}, {}, dict(state.features)
        for m in modules:
            if m not in cached:
                row[m] = newest(obs, m)
                x = obs[OBS_KEY[m]]
                feats[m] = encode(state.params, state.frozen, m, x[:, -net_cfg.frames_used:] if m in STACKED else x)
                continue
            f = encode(state.params, state.frozen, m, newest(obs, m))  # (N, F)
            row[m] = f
            if mirror:
                row[m + MIRROR_SUFFIX] = encode(state.params, state.frozen, m, mirror_module_input(m, newest(obs, m)))
            if m in STACKED:
                history[m], feats[m] = push_features(history[m], f, step)
            else:
                feats[m] = f
        return feats, row, history

    # ------------------------------------------------------------------ one iteration
    def iteration(state: TrainState, _):
        key, k_explore, k_random, k_learn = jax.random.split(state.key, 4)
        feats, row, history = observe(state)

        # act: epsilon-greedy over the lattice actions
        greedy = jnp.argmax(head(state.params, state.frozen, feats), axis=-1)
        eps = epsilon(stage, state.iteration * num_envs)
        explore = jax.random.uniform(k_explore, (num_envs,)) < eps
        action = jnp.where(explore, jax.random.randint(k_random, (num_envs,), 0, num_actions), greedy)

        # step the envs (auto-reset) and store the transition
        env_state = venv.step(state.env, action)
        m = env_state.env.metrics
        buffer = replay.add(state.buffer, row, state.env.env.info["step"], action,
                            env_state.env.reward * stage.learner.reward_scale, env_state.env.done, m["valid"])
        if mesh is not None:  # keep the env axis split inside the loop body, too
            env_state = jax.lax.with_sharding_constraint(env_state, shardings.env)
            buffer = jax.lax.with_sharding_constraint(buffer, shardings.buffer)

        # learn: updates_per_iteration gradient steps once enough rows are stored. The
        # batches are drawn here, outside the cond and the scan: passing the (large) buffer
        # into their bodies makes XLA copy it every iteration.
        keys = jax.random.split(k_learn, stage.learner.updates_per_iteration)
        batches = jax.vmap(lambda k: replay.sample(buffer, k, stage.learner.batch_size, lags, stage.learner.n_step,
                                                   stage.learner.gamma))(keys)
        if mirror:  # (a key of its own, so that runs without it draw exactly as before)
            k_flip = jax.random.split(jax.random.fold_in(k_learn, 1), stage.learner.updates_per_iteration)
            batches = jax.vmap(lambda b, k: mirror_transitions(b, k, stage.learner.mirror, mirror_perm))(batches, k_flip)
        if batch_sharding is not None:  # data-parallel learning: each device takes a slice of
            batches = jax.lax.with_sharding_constraint(batches, batch_sharding)  # the batch

        def learn(carry):
            def one(carry, batch):
                params, target, opt_state, grad_steps = carry
                params, target, opt_state, grad_steps, loss, aux = update(
                    params, target, opt_state, state.frozen, grad_steps, batch)
                return (params, target, opt_state, grad_steps), (loss, aux["q_mean"])

            carry, (loss, q_mean) = jax.lax.scan(one, carry, batches)
            return carry, jnp.mean(loss), jnp.mean(q_mean)

        def skip(carry):
            return carry, jnp.float32(jnp.nan), jnp.float32(jnp.nan)

        ready = (buffer.total >= start_rows) & (state.iteration % stage.learner.update_every == 0)
        carry = (state.params, state.target_params, state.opt_state, state.grad_steps)
        (params, target, opt_state, grad_steps), loss, q_mean = jax.lax.cond(ready, learn, skip, carry)

        metrics = {**step_metrics(m, env_state.env.reward, eps),
                   "loss": loss,
                   "updated": ready,  # gradient steps ran in this iteration (loss is NaN when not)
                   "q_mean": q_mean}
        new_state = state.replace(params=params, target_params=target, opt_state=opt_state, buffer=buffer,
                                  env=env_state, features=history, key=key, iteration=state.iteration + 1,
                                  grad_steps=grad_steps)
        return new_state, metrics

    shapes = jax.eval_shape(init, jax.random.PRNGKey(0))
    shardings = state_shardings(mesh, shapes) if mesh is not None else None
    traces = [0]  # per trainer (chex's counter is keyed by the definition site, shared by stages)

    def _chunk(state: TrainState):
        traces[0] += 1
        if traces[0] > 1:  # a second trace means the state's shapes/dtypes/shardings changed
            raise AssertionError(f"stage {stage.name!r}: the training chunk was traced {traces[0]} times; "
                                 "it must compile once per trainer")
        return jax.lax.scan(iteration, state, None, length=stage.collection.chunk_iterations)

    if mesh is None:
        chunk = xla_options.jit(_chunk, donate_argnums=0)
        init_jit = jax.jit(init)

        def shard(state):
            return jax.device_put(state)
    else:
        # metrics come back replicated (small), so the host can read them on every process
        chunk = xla_options.jit(_chunk, donate_argnums=0, in_shardings=(shardings,),
                        out_shardings=(shardings, sharding.replicated(mesh)))
        init_jit = jax.jit(init, out_shardings=shardings)

        def shard(state):
            return sharding.put(state, shardings)
    update_jit = jax.jit(update)

    def init_state(key, params=None):
        params = params if params is not None else fresh_params(net, net_cfg, key)
        if mesh is not None:  # the inputs replicated on the mesh (they may sit on one device)
            key, params = sharding.put((key, params), sharding.replicated(mesh))
        return init_jit(key, params)

    return Trainer(init=init, init_state=init_state, chunk=chunk, train=whole_stage(stage, init_state, chunk),
                   loss_fn=loss_fn, update=update_jit,
                   tx=tx, net=net, env=env, venv=venv, stage=stage, net_cfg=net_cfg, observe=jax.jit(observe),
                   frozen=frozen, cached=cached,
                   mesh=mesh, shardings=shardings, shard=shard,
                   with_params=lambda state, trainable: state.replace(params=trainable, target_params=trainable))


def fresh_params(net: QNetwork, net_cfg: NetConfig, key) -> dict:
    """Every module's initial parameters, drawn as `init` draws them from the same key."""
    return jax.jit(lambda k: net.init(jax.random.split(k, 3)[1], dummy_observation(net_cfg))["params"])(key)


def whole_stage(stage: StageConfig, init_state: Callable, chunk: Callable) -> Callable:
    """key -> (final state, every iteration's metrics): init, then every chunk of the stage."""

    def train(key):
        state = init_state(key)
        outs = []
        for _ in range(stage.collection.iterations // stage.collection.chunk_iterations):
            state, metrics = chunk(state)
            outs.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)

    return train


def state_shardings(mesh, like: TrainState) -> TrainState:
    """The TrainState's shardings as a pytree prefix: env-axis leaves split over 'data'."""
    rep, env_axis, rows = sharding.replicated(mesh), sharding.env_sharding(mesh), sharding.replay_sharding(mesh)
    buf = like.buffer
    buffer = buf.replace(frames=jax.tree.map(lambda _: rows, buf.frames), step=rows, action=rows, reward=rows,
                         done=rows, valid=rows, total=rep)
    env = VecState(env=env_axis, pool=rep)
    return TrainState(params=rep, target_params=rep, frozen=rep, opt_state=rep, buffer=buffer, env=env,
                      features=jax.tree.map(lambda _: env_axis, like.features), key=rep, iteration=rep,
                      grad_steps=rep)
