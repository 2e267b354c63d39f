"""The in-graph replay buffer: frames rebuilt at episode boundaries, validity, ring wrap-around.

No env here: a synthetic stream whose frames encode (time, env, episode step), written by a
tiny Python model of the env's auto-reset and frame history (frames t-9, t-6, t-3, t, with
a fresh episode's history filled with its first frame) and of VecEnv's pending envs.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.env.ugv_env import FRAME_LAGS
from terranav_jax.train import replay

N_ENVS = 3
H, W, P = 2, 3, 5


def frame_value(t, e, step=0):
    return (1000.0 * e + t, float(e), float(step), 0.0)  # unique per (time, env); its episode step


class StreamModel:
    """Per env: episode lengths cycle; after a done, an env is sometimes pending for a step."""

    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)
        self.step = np.zeros(N_ENVS, int)
        self.history = [[frame_value(0, e)] * 10 for e in range(N_ENVS)]  # newest last
        self.pending = np.zeros(N_ENVS, bool)
        self.t = 0

    def obs(self):
        pose = np.zeros((N_ENVS, 4, 4), np.float32)
        for e in range(N_ENVS):
            hist = self.history[e]
            for j, lag in enumerate(FRAME_LAGS):
                pose[e, j] = hist[-1 - lag]
        depth = np.broadcast_to(pose[:, :, 0, None, None], (N_ENVS, 4, H, W)).astype(np.float32)
        points = np.broadcast_to(pose[:, -1, 0, None, None], (N_ENVS, P, 3)).astype(np.float32)
        return {"pose": pose, "depth": depth, "points": points}

    def advance(self):
        """One vectorised step: returns (done, valid, reward) of the transition from self.obs()."""
        self.t += 1
        done = np.zeros(N_ENVS, bool)
        valid = ~self.pending
        reward = np.zeros(N_ENVS, np.float32)
        for e in range(N_ENVS):
            if self.pending[e]:  # frozen terminal state, then reset at the end of this step
                self.pending[e] = False
                self._reset(e)
                continue
            self.step[e] += 1
            self.history[e] = self.history[e][1:] + [frame_value(self.t, e, self.step[e])]
            reward[e] = frame_value(self.t, e)[0]
            done[e] = self.rng.random() < 0.15
            if done[e]:
                if self.rng.random() < 0.4:
                    self.pending[e] = True  # no reset slot: keeps the terminal observation
                else:
                    self._reset(e)
        return done, valid, reward

    def _reset(self, e):
        self.step[e] = 0
        self.history[e] = [frame_value(self.t, e)] * 10


STACKED = ("pose", "depth")


def newest(obs):
    """The replay row of an observation: the newest frame of the stacked keys."""
    return {k: (v[:, -1] if k in STACKED else v) for k, v in obs.items()}


def fill(rows: int, steps: int, seed=0):
    model = StreamModel(seed)
    example = jax.tree.map(lambda a: a[0], newest(model.obs()))
    buf = replay.init(example, N_ENVS, rows, STACKED)
    add = jax.jit(replay.add)
    log = []  # (obs, action, reward, done, valid) per time
    for t in range(steps):
        obs = model.obs()
        step = model.step.copy()
        action = (np.arange(N_ENVS) + t) % 7
        done, valid, reward = model.advance()
        log.append((obs, action, reward, done, valid))
        buf = add(buf, newest(obs), jnp.asarray(step), jnp.asarray(action), jnp.asarray(reward),
                  jnp.asarray(done), jnp.asarray(valid))
    return buf, log


@pytest.fixture(scope="module")
def filled():
    return fill(rows=40, steps=100)


def test_sample_rebuilds_observations_exactly(filled):
    buf, log = filled
    batch = jax.jit(replay.sample, static_argnums=(2, 3))(buf, jax.random.PRNGKey(0), 512, FRAME_LAGS)
    batch = jax.device_get(batch)
    n_boundary = 0
    for i in range(512):
        t, e = int(batch["t"][i]), int(batch["env"][i])
        obs, action, reward, done, valid = log[t]
        assert valid[e], "a pending (invalid) row was sampled"
        np.testing.assert_array_equal(batch["obs"]["pose"][i], obs["pose"][e])
        np.testing.assert_array_equal(batch["obs"]["depth"][i], obs["depth"][e])
        np.testing.assert_array_equal(batch["obs"]["points"][i], obs["points"][e])
        assert batch["action"][i] == action[e]
        assert batch["reward"][i] == reward[e]
        assert batch["done"][i] == done[e]
        if not done[e]:
            nxt = log[t + 1][0]
            np.testing.assert_array_equal(batch["next_obs"]["pose"][i], nxt["pose"][e])
            np.testing.assert_array_equal(batch["next_obs"]["depth"][i], nxt["depth"][e])
            np.testing.assert_array_equal(batch["next_obs"]["points"][i], nxt["points"][e])
        step = int(obs["pose"][e, -1, 2])
        n_boundary += step < max(FRAME_LAGS)
    assert n_boundary > 50, "the stream should exercise episode starts (clamped frame lags)"


def test_n_step_returns_stop_at_episode_ends(filled):
    """n = 3: R = r_t + g r_{t+1} + g^2 r_{t+2} cut after the first done, next_obs = row t + 3."""
    buf, log = filled
    n, gamma = 3, 0.5
    batch = jax.device_get(jax.jit(replay.sample, static_argnums=(2, 3, 4, 5))(
        buf, jax.random.PRNGKey(4), 512, FRAME_LAGS, n, gamma))
    cut = 0
    for i in range(512):
        t, e = int(batch["t"][i]), int(batch["env"][i])
        assert t + n <= len(log) - 1, "the n-th successor must be written"
        expected, ended = 0.0, False
        for k in range(n):
            _, _, reward, done, _ = log[t + k]
            expected += gamma ** k * reward[e]
            if done[e]:
                ended = True
                break
        np.testing.assert_allclose(batch["reward"][i], expected, rtol=1e-6)
        assert bool(batch["done"][i]) == ended
        if ended:
            cut += 1
        else:
            np.testing.assert_array_equal(batch["next_obs"]["pose"][i], log[t + n][0]["pose"][e])
            np.testing.assert_array_equal(batch["next_obs"]["depth"][i], log[t + n][0]["depth"][e])
    assert 20 < cut < 492, "the sample should mix cut and full 3-step returns"
    assert int(replay.num_sampleable(buf, FRAME_LAGS, n)) < int(replay.num_sampleable(buf, FRAME_LAGS, 1))


def test_sampling_covers_rows_uniformly_and_only_sampleable(filled):
    buf, _ = filled
    mask = np.asarray(replay.sampleable(buf, FRAME_LAGS))
    batch = jax.device_get(jax.jit(replay.sample, static_argnums=(2, 3))(buf, jax.random.PRNGKey(1), 20000, FRAME_LAGS))
    rows = buf.step.shape[0]
    counts = np.zeros_like(mask, int)
    np.add.at(counts, (batch["t"] % rows, batch["env"]), 1)
    assert counts[~mask].sum() == 0
    expected = 20000 / mask.sum()
    assert counts[mask].min() > 0.4 * expected and counts[mask].max() < 1.8 * expected


def test_ring_wraparound_never_uses_overwritten_frames():
    rows = 16
    buf, log = fill(rows=rows, steps=57, seed=3)
    assert int(buf.total) == 57
    batch = jax.device_get(jax.jit(replay.sample, static_argnums=(2, 3))(buf, jax.random.PRNGKey(2), 256, FRAME_LAGS))
    oldest = 57 - rows
    assert batch["t"].min() >= oldest and batch["t"].max() <= 55  # successor written
    for i in range(256):
        t, e = int(batch["t"][i]), int(batch["env"][i])
        np.testing.assert_array_equal(batch["obs"]["pose"][i], log[t][0]["pose"][e])


def test_nothing_sampleable_before_enough_rows():
    buf, _ = fill(rows=16, steps=1)
    assert int(replay.num_sampleable(buf, FRAME_LAGS)) == 0
    buf, _ = fill(rows=16, steps=3)
    assert int(replay.num_sampleable(buf, FRAME_LAGS)) > 0  # rows at episode step 0 need no history


def test_next_observation_frames_shared_with_the_observation():
    """frame lag L + n of s_{t+n} is frame lag L of s_t: only the others are new."""
    assert replay.frame_plan(FRAME_LAGS, 3) == (1, 2, 3, None)
    assert replay.frame_plan(FRAME_LAGS, 1) == (None, None, None, None)
    assert replay.frame_plan(FRAME_LAGS, 6) == (2, 3, None, None)


def test_memory_per_transition_and_storage_dtype():
    example = {"pose": np.zeros((4,)), "depth": np.zeros((50, 50)), "points": np.zeros((64, 3))}
    dtypes = {"pose": np.float32, "depth": np.float16, "points": np.float16}
    # newest pose frame 16 B + depth 2500 x 2 B + points 192 x 2 B + 12 B of action/reward/step/flags
    assert replay.bytes_per_transition(example, dtypes) == 16 + 5000 + 384 + 12
    assert replay.bytes_per_transition({"pose": np.zeros((4,))}) == 28
    buf = replay.init(jax.tree.map(jnp.asarray, example), 2, 8, STACKED, dtypes)
    chex.assert_shape(buf.frames["depth"], (8, 2, 50, 50))
    chex.assert_shape(buf.frames["pose"], (8, 2, 4))
    assert buf.frames["depth"].dtype == jnp.float16 and buf.frames["pose"].dtype == jnp.float32
