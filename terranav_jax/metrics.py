"""The paper's evaluation metrics (IV-B-2, Table VII) and training-curve statistics (Tables IV, VI).

Pure numpy functions, no JAX: they run on per-episode records from
`python -m terranav_jax.evaluate`, from the trainer's `episodes.csv`, or on hand-made
lists in tests.

Per-episode records
-------------------
Either a mapping of equal-length columns or a list of row mappings, with these fields
(missing outcome flags read False):

==================  ======  ==============================================================
field               type    meaning
==================  ======  ==============================================================
success             bool    reached the goal (d < 1 m)
overturn            bool    |roll| or |pitch| > 30 deg
collision           bool    d_obs < 0.8 m or a chassis strike on the terrain
timeout             bool    hit the scenario's max_steps
out_of_bounds       bool    left the height field
blowup              bool    physics produced NaN / inf
strike              bool    the chassis touched the terrain (optional; False if absent)
stuck               bool    no progress toward the goal when it ended (optional; False if absent)
episode_return      float   sum of the step rewards of the episode
episode_length      int     control steps taken (>= 1)
travelled           float   path length driven (m), horizontal
==================  ======  ==============================================================

Episode metrics (`episode_metrics`: the one summary of a set of episodes, the JSON keys of the
evaluate CLI and of the trainer's evaluations, eval_final.json and done.json)
-----------------------------------------------------------------------------------------------
``success_rate``            fraction of episodes that reached the goal
``overturn_rate``           fraction that ended by overturning
``collision_rate``          fraction that ended by a collision (obstacle or terrain strike)
``avg_speed_mps``           mean over episodes of travelled / (episode_length * control_dt)
``avg_success_distance_m``  mean ``travelled`` over successful episodes (None if none)
``single_step_reward``      sum of returns / sum of steps: the mean reward per control step
                            over every step of every episode
``avg_episode_reward``      mean ``episode_return`` over episodes
plus ``episodes``, ``timeout_rate``, ``out_of_bounds_rate``, ``blowup_rate``,
``strike_rate`` (the chassis touched the terrain; not an outcome), ``avg_episode_length_steps``,
``avg_travelled_m``, ``stuck_rate`` and ``timeout_stuck_rate`` (terranav_jax.rollout's stuck
rule). The outcome rates of one episode set add up to 1.

Training-curve statistics (`training_progress`, Table VI; `convergence`, Tables IV and VI)
----------------------------------------------------------------------------------------
The curve is the per-episode training return in order of completion, smoothed by a
trailing moving average of ``window`` episodes (``s[i] = mean(r[i-window+1 .. i])``,
shorter at the start; ``window=1`` is the raw curve).

* ``min``, ``max``, ``start``, ``end``, ``delta`` over episodes ``span = (0, 600)``:
  extremes of the smoothed curve in the span, its first and last value there and
  ``end - start``.
* **Convergence.** Let ``L`` be the mean of the smoothed curve over its final ``tail``
  fraction of episodes (at least ``window`` episodes) and ``band = max(tol * (max(s) -
  min(s)), NOISE_Z * sigma / sqrt(window))``: 10 % of the smoothed curve's range, or three
  standard errors of a window's mean where that is wider (``sigma``: the spread of the
  tail's single returns about their own straight line, `tail_line`). A band narrower than
  the smoothing's own noise would be left by a curve at a constant level: with many envs a
  training curve is returns of successes and failures mixed, and ``window`` episodes of it
  move by more than 10 % of the range. A tail whose straight line moves by more than the band
  is still trending (a trend is seen through the noise over the whole tail, not one window). The *convergence episode* is the first episode ``e`` from
  which the smoothed curve stays inside ``[L - band, L + band]`` until the end of training;
  the *convergence value* is the mean raw return over episodes ``e .. end``. Defaults:
  ``window=20, tail=0.1, tol=0.1`` (within 10 % of the curve's range of its final level
  for good). If the curve leaves the band anywhere inside that final window (so it has not
  stayed there for at least ``tail`` of training; e.g. it is still rising or falling at
  the end) the curve has not converged and both are None.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

OUTCOMES = ("success", "overturn", "collision", "timeout", "out_of_bounds", "blowup")
RECORD_FIELDS = OUTCOMES + ("episode_return", "episode_length", "travelled")

# The seven metrics of IV-B-2, in Table VII's column order: JSON key -> column title.
METRIC_KEYS = {
    "success_rate": "Success Rate",
    "overturn_rate": "Overturn Rate",
    "collision_rate": "Collision Rate",
    "avg_speed_mps": "Average Speed (m/s)",
    "avg_success_distance_m": "Average Distance in Successful Episodes (m)",
    "single_step_reward": "Single Step Reward",
    "avg_episode_reward": "Average Episode Reward",
}
EXTRA_KEYS = ("episodes", "timeout_rate", "out_of_bounds_rate", "blowup_rate", "strike_rate",
              "avg_episode_length_steps", "avg_travelled_m", "stuck_rate", "timeout_stuck_rate")

# The stuck rule of terranav_jax.rollout: no STUCK_PROGRESS metres toward the goal in STUCK_WINDOW steps
STUCK_WINDOW = 50
STUCK_PROGRESS = 0.5

SPAN = (0, 600)  # Table VI: "Training Progress Statistics for Episodes 0 to 600"
WINDOW = 20
TAIL = 0.1
TOL = 0.1
NOISE_Z = 3.0  # the band is at least this many standard errors of a window's mean (convergence)


def as_columns(records: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Per-episode records (columns or rows) -> {field: 1-D numpy array}, validated."""
    if isinstance(records, Mapping):
        cols = {k: np.asarray(v) for k, v in records.items()}
    else:
        rows = list(records)
        keys = set().union(*(r.keys() for r in rows)) if rows else set(RECORD_FIELDS)
        cols = {k: np.asarray([r.get(k, 0) for r in rows]) for k in keys}
    for k in ("episode_return", "episode_length", "travelled"):
        if k not in cols:
            raise KeyError(f"episode records need a {k!r} field (have: {sorted(cols)})")
    n = len(cols["episode_return"])
    out = {}
    for k in OUTCOMES + ("strike", "stuck"):
        v = cols.get(k, np.zeros(n, bool))
        out[k] = np.asarray(v).astype(bool).reshape(-1)
    for k in ("episode_return", "episode_length", "travelled"):
        out[k] = np.asarray(cols[k], np.float64).reshape(-1)
    for k, v in out.items():
        if len(v) != n:
            raise ValueError(f"episode records: field {k!r} has {len(v)} entries, expected {n}")
    return out


def _nan_to_none(x: float):
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def episode_metrics(records, control_dt: float = 0.1) -> dict[str, Any]:
    """The seven IV-B-2 metrics (+ extras) of a set of episodes; JSON-safe (None for NaN)."""
    c = as_columns(records)
    n = len(c["episode_return"])
    out: dict[str, Any] = {"episodes": int(n)}
    if n == 0:
        return {**out, **{k: None for k in METRIC_KEYS}, **{k: None for k in EXTRA_KEYS[1:]}}
    out["success_rate"] = float(c["success"].mean())
    out["overturn_rate"] = float(c["overturn"].mean())
    out["collision_rate"] = float(c["collision"].mean())
    steps = np.maximum(c["episode_length"], 1.0)
    out["avg_speed_mps"] = float(np.mean(c["travelled"] / (steps * control_dt)))
    succ = c["success"]
    out["avg_success_distance_m"] = float(c["travelled"][succ].mean()) if succ.any() else None
    out["single_step_reward"] = float(c["episode_return"].sum() / steps.sum())
    out["avg_episode_reward"] = float(c["episode_return"].mean())
    out["timeout_rate"] = float(c["timeout"].mean())
    out["out_of_bounds_rate"] = float(c["out_of_bounds"].mean())
    out["blowup_rate"] = float(c["blowup"].mean())
    out["strike_rate"] = float(c["strike"].mean())  # chassis touched the terrain (not an outcome)
    out["avg_episode_length_steps"] = float(c["episode_length"].mean())
    out["avg_travelled_m"] = float(c["travelled"].mean())
    # stuck (terranav_jax.rollout): no progress toward the goal over the last window when it ended
    out["stuck_rate"] = float(c["stuck"].mean())
    out["timeout_stuck_rate"] = float((c["stuck"] & c["timeout"]).mean())
    return out


# ---------------------------------------------------------------- training curves
def smooth(returns: Iterable[float], window: int = WINDOW) -> np.ndarray:
    """Trailing moving average: s[i] = mean(r[max(0, i - window + 1) .. i])."""
    r = np.asarray(list(returns) if not isinstance(returns, np.ndarray) else returns, np.float64).reshape(-1)
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if r.size == 0:
        return r
    c = np.concatenate([[0.0], np.cumsum(r)])
    i = np.arange(r.size)
    lo = np.maximum(0, i - window + 1)
    return (c[i + 1] - c[lo]) / (i + 1 - lo)


def tail_line(r) -> tuple[float, float]:
    """(change, noise) of returns about their least-squares line: how far the line moves from
    the first to the last, and the spread of single returns about it (ddof 2); (0, 0) for fewer
    than 3."""
    r = np.asarray(r, np.float64)
    if r.size < 3:
        return 0.0, 0.0
    x = np.arange(r.size, dtype=np.float64)
    line = np.polyfit(x, r, 1)
    resid = r - np.polyval(line, x)
    return float(abs(line[0]) * (r.size - 1)), float(np.sqrt((resid ** 2).sum() / (r.size - 2)))


def convergence(returns, window: int = WINDOW, tail: float = TAIL, tol: float = TOL) -> dict[str, Any]:
    """Convergence episode and value of a reward curve (definition in the module docstring).

    Returns {"episode": int | None, "value": float | None, "level": L, "band": band}.
    """
    r = np.asarray(returns, np.float64).reshape(-1)
    if r.size == 0:
        return {"episode": None, "value": None, "level": None, "band": None}
    s = smooth(r, window)
    n_tail = max(int(math.ceil(tail * r.size)), min(window, r.size), 1)
    level = float(s[-n_tail:].mean())
    spread = float(s.max() - s.min())
    change, sigma = tail_line(r[-n_tail:])
    noise = NOISE_Z * sigma / math.sqrt(min(window, r.size))
    band = max(tol * spread, noise) if max(spread, noise) > 0 else 1e-9
    inside = np.abs(s - level) <= band + 1e-12
    if not inside[-1] or change > band:  # off its level at the end, or its final tail still trending
        return {"episode": None, "value": None, "level": level, "band": band}
    outside = np.nonzero(~inside)[0]
    episode = int(outside[-1] + 1) if outside.size else 0
    if r.size - episode < n_tail:  # the final-level window itself leaves the band: still moving
        return {"episode": None, "value": None, "level": level, "band": band}
    return {"episode": episode, "value": float(r[episode:].mean()), "level": level, "band": band}


def training_progress(returns, span: tuple[int, int] = SPAN, window: int = WINDOW, tail: float = TAIL,
                      tol: float = TOL) -> dict[str, Any]:
    """Table VI's row for one reward curve: span statistics, convergence episode and value.

    Keys: min, max, start, end, delta (over episodes span[0]..span[1] of the smoothed
    curve), span_episodes (how many episodes of the span exist), span_complete,
    convergence_episode, convergence_value, episodes (total), window.
    """
    r = np.asarray(returns, np.float64).reshape(-1)
    s = smooth(r, window)
    lo, hi = span
    part = s[lo : hi + 1]
    out: dict[str, Any] = {"episodes": int(r.size), "window": int(window), "span": [int(lo), int(hi)],
                           "span_episodes": int(part.size), "span_complete": bool(r.size > hi)}
    if part.size:
        out.update(min=float(part.min()), max=float(part.max()), start=float(part[0]), end=float(part[-1]),
                   delta=float(part[-1] - part[0]))
    else:
        out.update(min=None, max=None, start=None, end=None, delta=None)
    conv = convergence(r, window, tail, tol)
    out["convergence_episode"] = conv["episode"]
    out["convergence_value"] = _nan_to_none(conv["value"])
    return out


def wall_time_at(iterations, log_iterations, log_wall_s) -> np.ndarray:
    """Wall-clock seconds at given training iterations, interpolated from a log of
    (iteration, wall_s) pairs (the trainer writes wall_s at every chunk end); (0, 0) is
    prepended, and iterations past the log extrapolate flat."""
    it = np.concatenate([[0.0], np.asarray(log_iterations, np.float64)])
    ws = np.concatenate([[0.0], np.asarray(log_wall_s, np.float64)])
    order = np.argsort(it, kind="stable")
    return np.interp(np.asarray(iterations, np.float64), it[order], ws[order])


def convergence_time_s(episode_iterations, returns, log_iterations, log_wall_s, window: int = WINDOW,
                       tail: float = TAIL, tol: float = TOL) -> float | None:
    """Table IV's convergence time: wall seconds of training at the convergence episode."""
    conv = convergence(returns, window, tail, tol)
    if conv["episode"] is None:
        return None
    it = np.asarray(episode_iterations, np.float64)[conv["episode"]]
    return float(wall_time_at([it], log_iterations, log_wall_s)[0])
