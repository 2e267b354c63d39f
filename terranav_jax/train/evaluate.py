"""Greedy evaluation during training: `evaluate_policy(env, net, params, key, num_episodes)`.

The episodes run through the project's one rollout (`terranav_jax.rollout`: a queue of episode
keys over a fixed number of env slots, in one jitted `lax.while_loop`); episode i starts from
`split(key, num_episodes)[i]`. The greedy policy is argmax of Q over the lattice actions; a
QNetwork's Q comes from per-frame features (`frame_features.FeatureQ`: each frame encoded once).

The compiled rollout is cached per (env, net, capacity, slots), and the episode count is
traced: a stage's screens, validations and test evaluation (`capacity` = its eval_episodes)
share one program, and new parameters never retrace.
"""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np

from terranav_jax.metrics import OUTCOMES
from terranav_jax.rollout import FLAGS, REWARD_TERMS, make_rollout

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


class Evaluator:
    """`(params, key, num_episodes) -> records` (numpy-ready arrays of num_episodes), with an
    optional ahead-of-time compile in a thread."""

    def __init__(self, env, net, capacity: int, slots: int | None = None):
        from terranav_jax.frame_features import FeatureQ
        from terranav_jax.nets import QNetwork

        net = _as_module(net)
        keys = _observation_keys(net)

        def raw_q(params, obs, key, actions):
            return net.apply({"params": params}, obs if keys is None else {k: obs[k] for k in keys})

        q_fn = FeatureQ(net) if isinstance(net, QNetwork) else raw_q  # FeatureQ: each frame encoded once

        self.env = env
        self.capacity = int(capacity)
        self.jitted = make_rollout(env, q_fn, self.capacity, slots)
        self.compiled = None
        self._thread = None
        self._error = None
        self._lock = threading.Lock()

    def _args(self, params, key, num_episodes: int, need: int = 0, first: int = 0):
        if not 1 <= num_episodes <= self.capacity:
            raise ValueError(f"num_episodes must be in [1, {self.capacity}], got {num_episodes}")
        if first < 0:
            raise ValueError(f"first must be >= 0, got {first}")
        # episode i of a key is split(key, n)[i] for every n > i (threefry's split is a prefix of a
        # longer one), so episodes first .. first + num - 1 are those of a longer evaluation
        keys = jax.random.split(jnp.asarray(key), first + num_episodes)[first:]
        keys = jnp.concatenate([keys, jnp.zeros((self.capacity - num_episodes,) + keys.shape[1:], keys.dtype)])
        lanes = jnp.full((self.capacity,), -1, jnp.int32)
        return (params, keys, lanes, jnp.int32(num_episodes), self.env.params, jax.random.PRNGKey(0),
                jnp.asarray(False), jnp.int32(need))

    def compile_async(self, params_like, key_like) -> None:
        """Compile for these shapes in a background thread (e.g. while training runs); nothing
        to do when it is compiled or compiling (restarts side by side share one evaluator)."""
        with self._lock:
            if self.compiled is None and not self.compiling():
                self._start_compile(params_like, key_like)

    def _start_compile(self, params_like, key_like) -> None:
        abstract = lambda t: jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), x.dtype), t)  # noqa: E731
        args = abstract(self._args(params_like, key_like, self.capacity))

        def work():
            try:
                self.compiled = self.jitted.lower(*args).compile()
            except Exception as e:  # pragma: no cover - reported when the evaluator is called
                self._error = e

        self._thread = threading.Thread(target=work, name="eval-compile", daemon=True)
        self._thread.start()

    def compiling(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self) -> None:
        """Until the background compile (if any) is done. A process must not exit while XLA
        compiles in another thread: the interpreter's shutdown aborts it with a C++ error."""
        thread = self._thread  # read once: another thread may be waiting too
        if thread is not None:
            thread.join()

    def __call__(self, params, key, num_episodes: int | None = None, need: int = 0, first: int = 0) -> dict:
        num = self.capacity if num_episodes is None else int(num_episodes)
        args = self._args(params, key, num, need, int(first))
        self.wait()
        out = None
        if self.compiled is not None and self._error is None:
            try:
                out = self.compiled(*args)
            except (TypeError, ValueError):  # other shapes than compiled for: plain jit
                out = None
        if out is None:
            out = self.jitted(*args)
        records = out[0]
        return {k: v[:num] for k, v in records.items()}


def evaluator(env, net, capacity: int, slots: int | None = None) -> Evaluator:
    """The cached Evaluator of (env, net, capacity, slots)."""
    net = _as_module(net)
    cache_key = (id(env), net, int(capacity), slots)
    entry = _CACHE.get(cache_key)
    if entry is None or entry[0] is not env:
        entry = (env, Evaluator(env, net, int(capacity), slots))
        _CACHE[cache_key] = entry
    return entry[1]


def forget_evaluators() -> None:
    """Drops the cached evaluators (train/programs.py: a long process's memory maps)."""
    _CACHE.clear()


def evaluate_policy(env, net, params, key, num_episodes: int, capacity: int | None = None,
                    slots: int | None = None, need: int = 0, first: int = 0) -> dict[str, np.ndarray]:
    """Greedy episodes of `net` (a QNetwork, or a NetConfig) with `params` on `env` (a UGVEnv).

    Returns per-episode numpy arrays: the outcome flags (success, collision, overturn,
    timeout, out_of_bounds, blowup, strike), episode_return, episode_length (steps),
    travelled (m), speed_mean (m/s), start_distance and final_distance (m), per-term reward
    sums r_dis_sum ... r_rp_sum, and finished (`terranav_jax.metrics.episode_metrics` summarises
them). `key` is a raw PRNG key. `capacity` (default:
    num_episodes) is the largest episode count the compiled program serves. With `need` > 0
    the episodes stop as soon as fewer than `need` of them can still succeed (the rollout's
    "decided early"); only the `finished` ones are then filled in. `first` > 0 runs episodes
    first .. first + num_episodes - 1 of `key` (the rest of an evaluation whose first episodes
    ran before: a screen inside a validation).
    """
    records = evaluator(env, net, capacity or num_episodes, slots)(params, key, num_episodes, need, first)
    return {k: np.asarray(v) for k, v in jax.device_get(records).items()}


__all__ = ["FLAGS", "OUTCOMES", "REWARD_TERMS", "Evaluator", "evaluate_policy", "evaluator"]
