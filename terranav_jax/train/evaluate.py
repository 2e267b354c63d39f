"""Greedy evaluation: `evaluate_policy(env, net, params, key, num_episodes)`.

All episodes run in parallel (one env each, `jax.vmap` of `env.reset` / `env.transition`,
no auto-reset) inside one jitted `lax.while_loop` that stops when every episode is over or
after the scenario's `max_steps`. Each episode's outcome is latched at its first `done`.
The policy is greedy: argmax of Q over the lattice actions.

The jitted function is cached per (env, net, num_episodes), so repeated evaluations with
new parameters (e.g. during training) do not retrace; the scenario's numbers
(`env.params`) are traced arguments, not constants.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

OUTCOMES = ("success", "collision", "overturn", "timeout", "out_of_bounds", "blowup", "strike")
_CACHE: dict = {}


def _as_module(net):
    from terranav_jax.nets import NetConfig, QNetwork

    return QNetwork(net) if isinstance(net, NetConfig) else net


def _observation_keys(net) -> tuple[str, ...] | None:
    cfg = getattr(net, "cfg", None)
    if cfg is None:
        return None
    from terranav_jax.nets import observation_shapes

    return tuple(observation_shapes(cfg))


def make_evaluate(env, net, num_episodes: int):
    """The jitted `(params, key) -> records` for this env, network and episode count."""
    net = _as_module(net)
    keys = _observation_keys(net)
    max_steps = int(env.scenario.max_steps)

    def pick(obs):
        return obs if keys is None else {k: obs[k] for k in keys}

    def run(params, key, scenario_params):
        # the scenario's numbers are traced, not constants: same-shaped scenarios share a compile
        states = jax.vmap(lambda k: env.reset(k, scenario_params))(jax.random.split(key, num_episodes))
        n = num_episodes
        zf = jnp.zeros((n,), jnp.float32)
        rec = {
            **{k: jnp.zeros((n,), bool) for k in OUTCOMES},
            "episode_return": zf, "episode_length": zf, "travelled": zf, "speed_sum": zf,
            "distance_to_goal": zf, "start_distance": states.metrics["distance_to_goal"],
            **{f"{k}_sum": zf for k in ("r_dis", "r_target", "r_obs", "r_col", "r_rp")},
        }
        finished = jnp.zeros((n,), bool)

        def cond(carry):
            _, _, finished, t = carry
            return (t < max_steps) & ~jnp.all(finished)

        def body(carry):
            states, rec, finished, t = carry
            q = net.apply({"params": params}, pick(states.obs))
            action = jnp.argmax(q, axis=-1)
            new = jax.vmap(env.transition)(states, action)
            m = new.metrics
            live = ~finished
            add = lambda k: jnp.where(live, rec[k] + m[k[:-4]], rec[k])  # noqa: E731
            out = dict(rec)
            for k in ("r_dis", "r_target", "r_obs", "r_col", "r_rp"):
                out[f"{k}_sum"] = add(f"{k}_sum")
            out["speed_sum"] = jnp.where(live, rec["speed_sum"] + m["speed"], rec["speed_sum"])
            ends = live & new.done
            for k in OUTCOMES:
                out[k] = jnp.where(ends, m[k], rec[k])
            for k in ("episode_return", "episode_length", "travelled", "distance_to_goal"):
                out[k] = jnp.where(live, m[k], rec[k])
            # finished episodes keep their state: no further physics is wasted on them
            states = jax.tree.map(lambda a, b: jnp.where(_bcast(live, a), a, b), new, states)
            return states, out, finished | new.done, t + 1

        _, rec, finished, _ = jax.lax.while_loop(cond, body, (states, rec, finished, jnp.zeros((), jnp.int32)))
        rec["finished"] = finished
        rec["speed_mean"] = rec.pop("speed_sum") / jnp.maximum(rec["episode_length"], 1.0)
        return rec

    return Evaluator(env, jax.jit(run))


class Evaluator:
    """`(params, key) -> records`, with an optional ahead-of-time compile in a thread."""

    def __init__(self, env, jitted):
        self.env = env
        self.jitted = jitted
        self.compiled = None
        self._thread = None
        self._error = None

    def compile_async(self, params_like, key_like) -> None:
        """Compile for these shapes in a background thread (e.g. while training runs)."""
        import threading

        abstract = lambda t: jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), x.dtype), t)  # noqa: E731
        p, k = abstract(params_like), abstract(key_like)

        def work():
            try:
                self.compiled = self.jitted.lower(p, k, self.env.params).compile()
            except Exception as e:  # pragma: no cover - reported when the evaluator is called
                self._error = e

        self._thread = threading.Thread(target=work, name="eval-compile", daemon=True)
        self._thread.start()

    def __call__(self, params, key):
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.compiled is not None and self._error is None:
            try:
                return self.compiled(params, key, self.env.params)
            except (TypeError, ValueError):  # other shapes than compiled for: plain jit
                pass
        return self.jitted(params, key, self.env.params)


def _bcast(mask, x):
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))


def evaluate_policy(env, net, params, key, num_episodes: int) -> dict[str, np.ndarray]:
    """Greedy episodes of `net` (a QNetwork, or a NetConfig) with `params` on `env` (a UGVEnv).

    Returns per-episode numpy arrays: the outcome flags (success, collision, overturn,
    timeout, out_of_bounds, blowup, strike), episode_return, episode_length (steps),
    travelled (m), speed_mean (m/s), distance_to_goal (m, final), start_distance (m) and
    per-term reward sums r_dis_sum ... r_rp_sum. `key` is a raw or typed PRNG key.
    """
    records = evaluator(env, net, num_episodes)(params, key)
    return {k: np.asarray(v) for k, v in jax.device_get(records).items()}


def evaluator(env, net, num_episodes: int) -> Evaluator:
    """The cached Evaluator of (env, net, num_episodes)."""
    net = _as_module(net)
    cache_key = (id(env), net, int(num_episodes))
    entry = _CACHE.get(cache_key)
    if entry is None or entry[0] is not env:
        entry = (env, make_evaluate(env, net, int(num_episodes)))
        _CACHE[cache_key] = entry
    return entry[1]


def summarize(records: dict[str, np.ndarray]) -> dict[str, Any]:
    """Rates and means over the episodes of `evaluate_policy` (plain floats, JSON-safe)."""
    n = len(records["success"])
    out: dict[str, Any] = {"episodes": int(n)}
    for k in OUTCOMES:
        out[f"{k}_rate"] = float(np.mean(records[k])) if n else 0.0
    for k in ("episode_return", "episode_length", "travelled", "speed_mean"):
        out[f"{k}_mean"] = float(np.mean(records[k])) if n else 0.0
    succ = records["success"].astype(bool)
    out["travelled_success_mean"] = float(np.mean(records["travelled"][succ])) if succ.any() else float("nan")
    steps = np.maximum(records["episode_length"], 1)
    out["step_reward_mean"] = float(np.mean(records["episode_return"] / steps)) if n else 0.0
    return out
