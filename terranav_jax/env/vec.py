"""A batch of envs with auto-reset from a pool of ready episodes.

Starting an episode (generating a terrain and sensing its first frame) costs more than a
physics step, and the usual `where(done, reset(key), state)` would start N episodes every
step to use one or two of them. `VecEnv` keeps a *pool* of ready fresh episodes instead:

* A finished env takes the next episode from the pool at the end of its step, through at
  most `resets_per_step` reset slots per step (a fixed-size scatter).
* The pool holds up to 2 x `resets_per_step` episodes. When fewer than `resets_per_step`
  are left, one refill starts `resets_per_step` new episodes in a batch (a `lax.cond`: steps
  without a refill cost nothing for resets). So the work is one episode start per episode
  played, in batches, whatever N is.
* An env that finished while no slot (or no pooled episode) was free is *pending*: its
  transitions are flagged `metrics["valid"] = False` (learners drop them), its reward is 0
  and `done` False, and it takes an episode at the end of a later step. It keeps stepping
  its finished episode meanwhile (nothing reads that state; freezing it would copy the whole
  batch every step).

Episodes come from the pool's own key stream: refill r starts its episodes from
`split(fold_in(pool_key, r), resets_per_step)`, in that order, and finished envs take them
in env order. So the episodes a run plays are fixed by its key, but which env slot plays
which episode depends on when envs finish. The observation after a done step is the fresh
episode's, as usual for auto-reset.

`reset(key)` starts every env on its own episode (`split(key, N)`; the pool starts empty);
`init(key)` starts every env pending, so that the first steps fill the batch through the
pool and `step` is the only program that traces `env.reset` (the trainer uses it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from terranav_jax.env.ugv_env import State, UGVEnv


@struct.dataclass
class ResetPool:
    states: State  # (capacity, ...) fresh single-env states, a ring
    head: jnp.ndarray  # () int32: ring index of the oldest unused episode
    count: jnp.ndarray  # () int32: unused episodes
    key: jnp.ndarray  # raw PRNG key of the pool's episode stream
    refills: jnp.ndarray  # () int32: refills so far (refill r uses fold_in(key, r))


@struct.dataclass
class VecState:
    env: State  # the batched env State, every leaf (N, ...)
    pool: ResetPool


class VecEnv:
    def __init__(self, env: UGVEnv, num_envs: int, resets_per_step: int | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = env
        self.num_envs = num_envs
        self.resets_per_step = max(1, min(num_envs, resets_per_step or -(-num_envs // 8)))
        self.pool_capacity = 2 * self.resets_per_step

    # ------------------------------------------------------------ start
    def _fresh_shapes(self, key, n: int) -> State:
        """Shapes of `_start` for n episodes: batched at resets_per_step only, the size the pool's
        refill starts episodes at (vmap batches a traced reset once per size, in seconds);
        another n only changes the leading axis."""
        shapes = jax.eval_shape(self._start, jax.random.split(key, self.resets_per_step))
        return jax.tree.map(lambda s: jax.ShapeDtypeStruct((n,) + s.shape[1:], s.dtype), shapes)

    def _empty_pool(self, key) -> ResetPool:
        shapes = self._fresh_shapes(key, self.resets_per_step)
        cap = self.pool_capacity
        states = jax.tree.map(lambda s: jnp.zeros((cap,) + s.shape[1:], s.dtype), shapes)
        zero = jnp.zeros((), jnp.int32)
        return ResetPool(states=states, head=zero, count=zero, key=key, refills=zero)

    def _start(self, keys) -> State:
        """Fresh episodes, one per key, with the env's scenario numbers."""
        return jax.vmap(lambda k: self.env.reset(k, self.env.params))(keys)

    def reset(self, key) -> VecState:
        """Every env on a fresh episode of its own (keys split(key, N)); an empty pool."""
        k_env, k_pool = jax.random.split(key)
        return VecState(env=self._start(jax.random.split(k_env, self.num_envs)), pool=self._empty_pool(k_pool))

    def init(self, key) -> VecState:
        """Every env pending on a zero state: the first steps fill the batch from the pool."""
        k_env, k_pool = jax.random.split(key)
        state = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), self._fresh_shapes(k_env, self.num_envs))
        info = dict(state.info)
        info["params"] = jax.tree.map(lambda p: jnp.broadcast_to(p, (self.num_envs,) + jnp.shape(p)),
                                      self.env.nominal_params)
        info["pending"] = jnp.ones((self.num_envs,), bool)
        return VecState(env=state.replace(info=info), pool=self._empty_pool(k_pool))

    # ------------------------------------------------------------ pool
    def _refill(self, pool: ResetPool) -> ResetPool:
        keys = jax.random.split(jax.random.fold_in(pool.key, pool.refills), self.resets_per_step)
        fresh = self._start(keys)
        where = (pool.head + pool.count + jnp.arange(self.resets_per_step)) % self.pool_capacity
        states = jax.tree.map(lambda s, f: s.at[where].set(f), pool.states, fresh)
        return pool.replace(states=states, count=pool.count + self.resets_per_step, refills=pool.refills + 1)

    # ------------------------------------------------------------ step
    def step(self, vs: VecState, actions) -> VecState:
        state, pool = vs.env, vs.pool
        pending = state.info["pending"]
        stepped = jax.vmap(self.env.transition)(state, actions)
        stepped = stepped.replace(
            reward=jnp.where(pending, 0.0, stepped.reward),
            done=jnp.where(pending, False, stepped.done),
            metrics={**stepped.metrics, "valid": ~pending},
        )
        need = pending | stepped.done
        pool = jax.lax.cond((pool.count < self.resets_per_step) & jnp.any(need), self._refill, lambda p: p, pool)
        rank = jnp.cumsum(need) - 1
        take = need & (rank < jnp.minimum(pool.count, self.resets_per_step))
        n_take = jnp.sum(take, dtype=jnp.int32)

        def start_episodes(state):
            idx = jnp.nonzero(take, size=self.resets_per_step, fill_value=self.num_envs)[0]
            slot = (pool.head + jnp.arange(self.resets_per_step)) % self.pool_capacity
            fresh = jax.tree.map(lambda p: p[slot], pool.states)
            merged = {name: jax.tree.map(lambda s, f: s.at[idx].set(f, mode="drop"),
                                         getattr(state, name), getattr(fresh, name))
                      for name in ("data", "obs", "info")}
            return state.replace(**merged)

        state = jax.lax.cond(n_take > 0, start_episodes, lambda s: s, stepped)
        info = dict(state.info)
        info["pending"] = need & ~take
        pool = pool.replace(head=(pool.head + n_take) % self.pool_capacity, count=pool.count - n_take)
        return VecState(env=state.replace(info=info), pool=pool)
