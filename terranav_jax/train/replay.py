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

  frames[k]  for a *stacked* key (one with a frame axis in the observation: raw pose (4,)
             or depth (H, W), or a frozen encoder's features of a frame), the NEWEST frame;
             the current-frame keys (points (N, 3), or their features) as they are;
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

Shared frames: with lags that are multiples of n (the default lags 9, 6, 3, 0 and n = 3),
frame lag L + n of the next observation IS frame lag L of the observation (row
t + n - min(L + n, s + n) = t - min(L, s), s the episode step of row t), so `sample` gathers
only the next observation's other frames and `frame_plan` tells the learner which next
frames it can take from the observation's (e.g. their features: each distinct frame is then
encoded once). When the episode ends within the n rows the next observation is masked out
of the target anyway.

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

@struct.dataclass
class ReplayState:
    frames: dict  # key -> (T, N, ...) newest frame / current value per row
    step: jnp.ndarray  # (T, N) int16 episode step of the row's observation
    action: jnp.ndarray  # (T, N) int32
    reward: jnp.ndarray  # (T, N) float32
    done: jnp.ndarray  # (T, N) bool
    valid: jnp.ndarray  # (T, N) bool
    total: jnp.ndarray  # () int32, rows written so far (the ring position is total % T)
    stacked: tuple = struct.field(pytree_node=False, default=())  # keys rebuilt over the frame lags


def capacity_rows(buffer_size: int, num_envs: int) -> int:
    return max(1, buffer_size // num_envs)


def init(row_example: dict, num_envs: int, rows: int, stacked=(), dtypes: dict | None = None) -> ReplayState:
    """An empty ring of `rows` time rows for `num_envs` envs.

    row_example: ONE env's row (no batch axis): the newest frame of each `stacked` key and the
    current value of the others, e.g. {'pose': (4,), 'depth': (H, W), 'points': (N, 3)}.
    dtypes: storage dtype per key (default float32), e.g. float16 for raw depth frames.
    """
    dtypes = dtypes or {}
    frames = {k: jnp.zeros((rows, num_envs) + tuple(np.shape(v)), dtypes.get(k, jnp.float32))
              for k, v in row_example.items()}
    z = lambda dt: jnp.zeros((rows, num_envs), dt)  # noqa: E731
    return ReplayState(frames=frames, step=z(jnp.int16), action=z(jnp.int32), reward=z(jnp.float32),
                       done=z(bool), valid=z(bool), total=jnp.zeros((), jnp.int32), stacked=tuple(stacked))


def bytes_per_transition(row_example: dict, dtypes: dict | None = None) -> int:
    """Bytes one row costs (see the module docstring)."""
    dtypes = dtypes or {}
    n = 4 + 4 + 2 + 1 + 1
    for k, v in row_example.items():
        n += int(np.prod(np.shape(v))) * np.dtype(dtypes.get(k, np.float32)).itemsize
    return n


def add(buf: ReplayState, row: dict, step, action, reward, done, valid) -> ReplayState:
    """Write one vectorised step: `row` holds each key's newest frame / current value (N, ...)
    of the observation the actions were taken in."""
    rows = buf.step.shape[0]
    i = buf.total % rows
    frames = {k: arr.at[i].set(row[k].astype(arr.dtype)) for k, arr in buf.frames.items()}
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


def frame_plan(lags: Sequence[int], n_step: int) -> tuple:
    """For each frame j of the next observation (lags[j]), the index of the observation's frame
    that is the same frame (lag lags[j] - n_step), or None when it is a new one."""
    lags = tuple(lags)
    return tuple(lags.index(lag - n_step) if lag - n_step in lags else None for lag in lags)


def _gather(buf: ReplayState, k, t_logical, env, src=None, dtype=jnp.float32):
    rows = buf.step.shape[0]
    arr = buf.frames[k]
    if src is None:
        return arr[t_logical % rows, env].astype(dtype)
    return arr[src % rows, env[:, None]].astype(dtype)  # (B, F, ...)


def _frame_rows(buf: ReplayState, t_logical, env, lags):
    """(B, F) logical rows of frames `lags` of the observations at rows t (clamped to the
    episode's first row, as the env's history is)."""
    s = buf.step[t_logical % buf.step.shape[0], env].astype(jnp.int32)
    return jnp.stack([t_logical - jnp.minimum(lag, s) for lag in lags], axis=1)


def _observation(buf: ReplayState, t_logical, env, lags, dtype=jnp.float32):
    """Rebuild the observation dict at logical rows t for envs `env` (both (B,))."""
    src = _frame_rows(buf, t_logical, env, lags)
    return {k: _gather(buf, k, t_logical, env, src if k in buf.stacked else None, dtype) for k in buf.frames}


def _next_observation(buf: ReplayState, obs: dict, t_next, env, lags, n_step: int, dtype=jnp.float32):
    """The observation at rows t + n, its shared frames taken from `obs` (see frame_plan)."""
    plan = frame_plan(lags, n_step)
    new = [j for j, i in enumerate(plan) if i is None]
    src = _frame_rows(buf, t_next, env, [lags[j] for j in new])
    out = {}
    for k in buf.frames:
        if k not in buf.stacked:
            out[k] = _gather(buf, k, t_next, env, None, dtype)
            continue
        fresh = _gather(buf, k, t_next, env, src, dtype)
        frames = [obs[k][:, plan[j]] if plan[j] is not None else fresh[:, new.index(j)] for j in range(len(lags))]
        out[k] = jnp.stack(frames, axis=1)
    return out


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
    obs = _observation(buf, t, env, lags)
    return {
        "obs": obs,
        "next_obs": _next_observation(buf, obs, t + n_step, env, lags, n_step),
        "action": buf.action[phys, env],
        "reward": reward,
        "done": done,
        "t": t,
        "env": env,
    }
