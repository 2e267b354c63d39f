"""Per-frame features in place of frame stacks: each frame is encoded once, when it is observed.

A stacked module (pose, image) reads frames t-9, t-6, t-3, t (eq. 5), so a policy that encodes
the raw stack every step encodes each frame four times. Encoders are per frame (`QNetwork.encode`),
so the stack's features can instead be read from a history of the features of the frames as they
came: `push_features` writes the newest frame's features into a per-env history of `HISTORY`
and reads the stack from it by the env's own history rule (a fresh episode repeats its first
frame). The training actor (train/dqn.py) keeps such a history for its frozen encoders, and the
greedy rollout (rollout.py) for every stacked module, through `FeatureQ`.
"""

from __future__ import annotations

import jax.numpy as jnp

from terranav_jax.env.ugv_env import FRAME_LAGS, HISTORY
from terranav_jax.nets import STACKED, QNetwork, feature_shapes
from terranav_jax.nets.qnet import OBS_KEY


def push_features(history, features, step):
    """(history, stacked): the newest frame's features (N, F) written into the feature history
    (N, HISTORY, F) at each env's step, and the stack of frames t-9, t-6, t-3, t read from it
    (N, 4, F), by the env's history rule (a fresh episode repeats its first frame)."""
    put = history.at[jnp.arange(history.shape[0]), step % HISTORY].set(features)
    history = jnp.where((step == 0)[:, None, None], features[:, None, :], put)
    lags = jnp.asarray(FRAME_LAGS, jnp.int32)
    return history, jnp.take_along_axis(history, ((step[:, None] - lags[None, :]) % HISTORY)[:, :, None], 1)


class FeatureQ:
    """The Q of a QNetwork on batched env observations, two ways that give the same values (to
    float rounding):

    * `q(params, obs, key, actions)`: from the raw frame stacks (stateless; the rollout's plain
      `q_fn` protocol, for callers that keep no memory);
    * `init_memory(batch)` and `step(params, obs, step, memory) -> (q, memory)`: each stacked
      module encodes only its newest frame, whose features go into `memory` (one feature history
      per stacked module, (batch, HISTORY, F)); `step` is each env's `info["step"]` (0 at an
      episode's first observation, which restarts that env's history). Every observation of
      an env must pass through `step` once, in order.

    Equal (hashable) for equal networks, so that compiled programs keyed by it are shared.
    """

    def __init__(self, net: QNetwork):
        self.net = net
        self.cfg = net.cfg
        self.keys = tuple(dict.fromkeys(OBS_KEY[m] for m in self.cfg.modalities))
        self.stacked = tuple(m for m in self.cfg.modalities if m in STACKED)

    def __eq__(self, other):
        return isinstance(other, FeatureQ) and other.net == self.net

    def __hash__(self):
        return hash(("FeatureQ", self.net))

    def __call__(self, params, obs, key=None, actions=None):
        return self.net.apply({"params": params}, {k: obs[k] for k in self.keys})

    def init_memory(self, batch: int) -> dict:
        sizes = feature_shapes(self.cfg)
        return {m: jnp.zeros((batch, HISTORY, sizes[m][-1]), jnp.float32) for m in self.stacked}

    def step(self, params, obs, step, memory: dict):
        variables = {"params": params}
        features, memory = {}, dict(memory)
        for m in self.cfg.modalities:
            x = obs[OBS_KEY[m]]
            if m in STACKED:
                newest = self.net.apply(variables, m, x[:, -1], method=QNetwork.encode)
                memory[m], features[m] = push_features(memory[m], newest, step)
            else:
                features[m] = self.net.apply(variables, m, x, method=QNetwork.encode)
        return self.net.apply(variables, features, method=QNetwork.head), memory
