"""An in-graph replay buffer for the four-frame observation, as pure `init / add / sample`.

Why our own and not flashbax: flashbax's flat/trajectory buffers store whatever pytree they
are given, so storing the env's observation would keep every depth frame four times
(t-9, t-6, t-3, t are all in the observation) and, with the next observation, eight
times. Its trajectory buffer can sample sequences, but not the *strided* (lags 9, 6, 3, 0)
and *episode-clamped* frame sets the env builds. The logic needed is ~100 lines, so we
write it here in the same pure-function style (state in, state out, jittable, no
callbacks) and keep the project free of another dependency.

Layout: time-major rings of shape (T, num_envs, ...), T = capacity // num_envs rows.
Row (t, e) holds what env e saw and did at vectorised step t:

  frames[k]  the NEWEST frame of observation key k (pose (4,), depth (H, W)); the
             current-frame keys (points (N, 3)) are stored as they are;
  step       the env's episode step count of that observation (info["step"]);
  action, reward, done (episode ended by this transition), valid (VecEnv flag: False
             for a pending env's frozen step; such rows are never sampled).

The observation at row (t, e) is rebuilt at sample time: frame lag L comes from row
t - min(L, step) of the same env. That is exactly what the env's history does, because
a fresh episode's history is filled with its first frame, and rows of one episode are
consecutive (a pending env only ever follows a done row). The next observation is row
t + 1 rebuilt the same way; after a done row it belongs to the next episode and is
masked out of the target by (1 - done).

n-step returns (`n_step` = n): the sample's reward is
R = sum_{k<n} gamma^k r_{t+k}, cut after the first done row, its `done` says whether the
episode ended within those n rows, and its `next_obs` is row t + n (masked out by done when
the episode ended earlier). Rows of one episode are consecutive, so without a done in
t..t+n-1 the rows t+1..t+n are that episode's. n = 1 is the one-step transition.

A row is sampled only when it is valid, rows up to t + n exist, and every frame it needs is
still in the ring. Sampling is uniform over such rows, exactly (integer cumsum +
searchsorted), with replacement.

Memory per transition (one row): sum of the newest-frame sizes plus 4 (action, int32) +
4 (reward) + 2 (step, int16) + 2 (done, valid) bytes. With `frame_dtype=float16` for the
image keys: pose-only 28 B; cpu-preset depth 50x50 -> 5 000 B; 64 points -> 384 B. A buffer
of the env's observations with next observations would take 8x the depth bytes.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

STACKED_KEYS = ("pose", "depth")  # observation keys with a frame axis (newest last)


@struct.dataclass
class ReplayState:
    frames: dict  # key -> (T, N, ...) newest frame / current value per row
    step: jnp.ndarray  # (T, N) int16 episode step of the row's observation
    action: jnp.ndarray  # (T, N) int32
    reward: jnp.ndarray  # (T, N) float32
    done: jnp.ndarray  # (T, N) bool
    valid: jnp.ndarray  # (T, N) bool
    total: jnp.ndarray  # () int32, rows written so far (the ring position is total % T)


def capacity_rows(buffer_size: int, num_envs: int) -> int:
    return max(1, buffer_size // num_envs)


def init(obs_example: dict, num_envs: int, rows: int, frame_dtype=jnp.float16) -> ReplayState:
    """An empty ring of `rows` time rows for `num_envs` envs.

    obs_example: ONE env's observation (no batch axis), e.g. {'pose': (4, 4), 'depth': (4, H, W)}.
    Keys other than 'pose' are stored in `frame_dtype` (pose stays float32: it is tiny).
    """
    frames = {}
    for k, v in obs_example.items():
        shape = v.shape[1:] if k in STACKED_KEYS else v.shape
        dtype = jnp.float32 if k == "pose" else frame_dtype
        frames[k] = jnp.zeros((rows, num_envs) + tuple(shape), dtype)
    z = lambda dt: jnp.zeros((rows, num_envs), dt)  # noqa: E731
    return ReplayState(frames=frames, step=z(jnp.int16), action=z(jnp.int32), reward=z(jnp.float32),
                       done=z(bool), valid=z(bool), total=jnp.zeros((), jnp.int32))


def bytes_per_transition(obs_example: dict, frame_dtype=np.float16) -> int:
    """Bytes one row costs (see the module docstring)."""
    n = 4 + 4 + 2 + 1 + 1
    for k, v in obs_example.items():
        shape = v.shape[1:] if k in STACKED_KEYS else v.shape
        itemsize = 4 if k == "pose" else np.dtype(frame_dtype).itemsize
        n += int(np.prod(shape)) * itemsize
    return n


def add(buf: ReplayState, obs: dict, step, action, reward, done, valid) -> ReplayState:
    """Write one vectorised step: obs is the batched env observation the actions were taken in."""
    rows = buf.step.shape[0]
    i = buf.total % rows
    frames = {}
    for k, arr in buf.frames.items():
        new = obs[k][:, -1] if k in STACKED_KEYS else obs[k]
        frames[k] = arr.at[i].set(new.astype(arr.dtype))
    return buf.replace(
        frames=frames,
        step=buf.step.at[i].set(jnp.minimum(step, np.iinfo(np.int16).max).astype(jnp.int16)),
        action=buf.action.at[i].set(action.astype(jnp.int32)),
        reward=buf.reward.at[i].set(reward.astype(jnp.float32)),
        done=buf.done.at[i].set(done),
        valid=buf.valid.at[i].set(valid),
        total=buf.total + 1,
    )


def _logical_times(buf: ReplayState):
    """(T,) logical time of each physical row, and the oldest time still held."""
    rows = buf.step.shape[0]
    size = jnp.minimum(buf.total, rows)
    oldest = buf.total - size
    phys = jnp.arange(rows, dtype=jnp.int32)
    return oldest + (phys - oldest) % rows, oldest


def sampleable(buf: ReplayState, lags: Sequence[int], n_step: int = 1) -> jnp.ndarray:
    """(T, N) bool: rows that may be sampled (valid, n successors written, frames still held)."""
    t, oldest = _logical_times(buf)
    t = t[:, None]
    back = jnp.minimum(max(lags), buf.step.astype(jnp.int32))
    return buf.valid & (t + n_step <= buf.total - 1) & (t - back >= oldest)


def num_sampleable(buf: ReplayState, lags: Sequence[int], n_step: int = 1) -> jnp.ndarray:
    return jnp.sum(sampleable(buf, lags, n_step), dtype=jnp.int32)


def _n_step_return(buf: ReplayState, t_logical, env, n_step: int, gamma: float):
    """(R, done): the discounted reward of rows t..t+n-1, cut after the first done."""
    rows = buf.step.shape[0]
    ret = jnp.zeros(t_logical.shape, jnp.float32)
    alive = jnp.ones(t_logical.shape, bool)
    for k in range(n_step):  # static and small (n <= a few)
        phys = (t_logical + k) % rows
        ret = ret + jnp.where(alive, (gamma ** k) * buf.reward[phys, env], 0.0)
        alive = alive & ~buf.done[phys, env]
    return ret, ~alive


def _observation(buf: ReplayState, t_logical, env, lags, dtype=jnp.float32):
    """Rebuild the observation dict at logical rows t for envs `env` (both (B,))."""
    rows = buf.step.shape[0]
    s = buf.step[t_logical % rows, env].astype(jnp.int32)
    obs = {}
    for k, arr in buf.frames.items():
        if k in STACKED_KEYS:
            src = jnp.stack([t_logical - jnp.minimum(lag, s) for lag in lags], axis=1)  # (B, F)
            obs[k] = arr[src % rows, env[:, None]].astype(dtype)  # (B, F, ...)
        else:
            obs[k] = arr[t_logical % rows, env].astype(dtype)
    return obs


def sample(buf: ReplayState, key, batch_size: int, lags: Sequence[int], n_step: int = 1,
           gamma: float = 1.0) -> dict:
    """A uniform batch (with replacement) of sampleable rows.

    Returns {'obs', 'action', 'reward', 'done', 'next_obs', 't', 'env'} with a leading
    batch axis; with n_step > 1, 'reward' is the n-step return discounted by `gamma` and
    'next_obs' the observation n rows later (see the module docstring). Only call when
    `num_sampleable(buf, lags, n_step) > 0` (the trainer's learning_starts guarantees it);
    otherwise the rows are arbitrary.
    """
    rows, num_envs = buf.step.shape
    mask = sampleable(buf, lags, n_step).ravel()
    cdf = jnp.cumsum(mask.astype(jnp.int32))
    u = jax.random.randint(key, (batch_size,), 0, jnp.maximum(cdf[-1], 1))
    flat = jnp.searchsorted(cdf, u, side="right").astype(jnp.int32)
    flat = jnp.minimum(flat, rows * num_envs - 1)
    phys, env = flat // num_envs, flat % num_envs
    t_log, _ = _logical_times(buf)
    t = t_log[phys]
    reward, done = _n_step_return(buf, t, env, n_step, gamma)
    return {
        "obs": _observation(buf, t, env, lags),
        "next_obs": _observation(buf, t + n_step, env, lags),
        "action": buf.action[phys, env],
        "reward": reward,
        "done": done,
        "t": t,
        "env": env,
    }
