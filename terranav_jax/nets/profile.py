"""Cost of a network: parameters, FLOPs (XLA's compiled cost analysis) and CPU timings.

FLOPs are what `jax.jit(...).lower(...).compile().cost_analysis()["flops"]` reports for
the forward pass of ONE observation (XLA counts a multiply-add as 2 FLOPs). Nothing is
allocated for it, so it works for the 59 M-parameter paper preset too.

Timings are wall-clock medians on whatever runs this (no asserts anywhere): one DQN
gradient step (online forward + backward on the batch, target-network forward on the
next observations, Adam update) and one forward of a batch.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from terranav_jax.nets.config import NetConfig
from terranav_jax.nets.params import count_params
from terranav_jax.nets.qnet import QNetwork, dummy_observation, init_params, param_shapes


def forward_flops(cfg: NetConfig) -> float:
    """FLOPs of one observation's forward pass, from XLA's cost analysis."""
    obs = jax.eval_shape(lambda: dummy_observation(cfg, (1,)))
    forward = jax.jit(lambda p, o: QNetwork(cfg).apply({"params": p}, o))
    cost = forward.lower(param_shapes(cfg), obs).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost  # older jax returned a list
    return float(cost["flops"])


def random_observation(cfg: NetConfig, batch: int, rng: np.random.Generator) -> dict:
    """Plausible random inputs (positive depths and ranges, points in the crop box)."""
    obs = {}
    for key, zeros in dummy_observation(cfg, (batch,)).items():
        scale = {"depth": 10.0, "laser": 10.0, "points": 2.5}.get(key, 1.0)
        obs[key] = jnp.asarray(rng.uniform(0, scale, zeros.shape), jnp.float32)
    return obs


def dqn_train_step(cfg: NetConfig, optimizer: optax.GradientTransformation, gamma: float = 0.99):
    """jit-ed (params, target_params, opt_state, batch) -> (params, opt_state, loss)."""
    model = QNetwork(cfg)

    def loss_fn(params, target_params, batch):
        q = model.apply({"params": params}, batch["obs"])
        q_taken = jnp.take_along_axis(q, batch["action"][:, None], axis=-1)[:, 0]
        q_next = model.apply({"params": target_params}, batch["next_obs"]).max(-1)
        target = batch["reward"] + gamma * (1.0 - batch["done"]) * jax.lax.stop_gradient(q_next)
        return optax.huber_loss(q_taken, target).mean()

    @jax.jit
    def step(params, target_params, opt_state, batch):
        loss, grads = jax.value_and_grad(loss_fn)(params, target_params, batch)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return step


def _seconds(fn, repeats: int) -> tuple[float, float, float]:
    """(median wall, min wall, median process CPU) seconds of fn() after warming up.

    Other processes may share the cores: the min wall time is then the better estimate of
    the uncontended time, and the CPU time (all threads) the work done per call.
    """
    jax.block_until_ready(fn())  # compile + warm up
    jax.block_until_ready(fn())
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.min(wall)), float(np.median(cpu))


def time_train_step(cfg: NetConfig, batch: int = 32, repeats: int = 50) -> tuple[float, float, float]:
    """(median wall, min wall, median CPU) seconds of one DQN gradient step at `batch`."""
    rng = np.random.default_rng(0)
    params = init_params(cfg, jax.random.key(0))
    optimizer = optax.adam(1e-3)
    opt_state = optimizer.init(params)
    data = dict(
        obs=random_observation(cfg, batch, rng),
        next_obs=random_observation(cfg, batch, rng),
        action=jnp.asarray(rng.integers(0, cfg.num_actions, batch), jnp.int32),
        reward=jnp.asarray(rng.normal(size=batch), jnp.float32),
        done=jnp.zeros(batch, jnp.float32),
    )
    step = dqn_train_step(cfg, optimizer)
    return _seconds(lambda: step(params, params, opt_state, data), repeats)


def time_forward(cfg: NetConfig, batch: int = 256, repeats: int = 50) -> tuple[float, float, float]:
    """(median wall, min wall, median CPU) seconds of one jit-ed forward of `batch` observations."""
    params = init_params(cfg, jax.random.key(0))
    obs = random_observation(cfg, batch, np.random.default_rng(0))
    forward = jax.jit(lambda p, o: QNetwork(cfg).apply({"params": p}, o))
    return _seconds(lambda: forward(params, obs), repeats)


def describe(cfg: NetConfig, flops: bool = True) -> dict:
    row = {"params": count_params(param_shapes(cfg))}
    if flops:
        row["gflop"] = forward_flops(cfg) / 1e9
    return row
