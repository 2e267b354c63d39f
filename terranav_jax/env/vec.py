"""A batch of envs with cheap auto-reset.

Generating a terrain costs more than a physics step on CPU, so resetting every env every
step (the usual `where(done, reset, state)`) would dominate. `VecEnv` resets at most
`resets_per_step` finished envs per step, gathered with a fixed-size `nonzero`. An env that
finished while no slot was free is *pending*: it stays frozen on its terminal state, its
transitions are flagged `metrics["valid"] = False` (learners drop them), and it is reset at
the end of a later step. With the default slot count (1/8 of the batch) pending envs are
rare. The observation after a done step is the fresh episode's, as usual for auto-reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from terranav_jax.env.ugv_env import State, UGVEnv


class VecEnv:
    def __init__(self, env: UGVEnv, num_envs: int, resets_per_step: int | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = env
        self.num_envs = num_envs
        self.resets_per_step = max(1, min(num_envs, resets_per_step or -(-num_envs // 8)))

    def reset(self, key) -> State:
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))

    def step(self, state: State, actions) -> State:
        pending = state.info["pending"]
        stepped = jax.vmap(self.env.transition)(state, actions)
        frozen = jax.tree.map(lambda old, new: jnp.where(_bcast(pending, new), old, new), state, stepped)
        frozen = frozen.replace(
            reward=jnp.where(pending, 0.0, stepped.reward),
            done=jnp.where(pending, False, stepped.done),
            metrics={**stepped.metrics, "valid": ~pending},
        )
        need = pending | frozen.done
        idx = jnp.nonzero(need, size=self.resets_per_step, fill_value=self.num_envs)[0]
        safe = jnp.minimum(idx, self.num_envs - 1)
        fresh = jax.vmap(self.env.reset)(frozen.info["key"][safe], jax.tree.map(lambda p: p[safe], frozen.info["params"]))
        keep = ("metrics", "reward", "done")
        merged = {}
        for name in ("data", "obs", "info"):
            merged[name] = jax.tree.map(lambda s, f: s.at[idx].set(f, mode="drop"),
                                        getattr(frozen, name), getattr(fresh, name))
        was_reset = jnp.zeros(self.num_envs, bool).at[idx].set(True, mode="drop")
        merged["info"]["pending"] = need & ~was_reset
        return frozen.replace(**merged)


def _bcast(mask, x):
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
