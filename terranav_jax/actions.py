"""Lattice-graph action space (paper III-A-2-b, Algorithm 1, Fig. 4).

The candidate actions are every (v, w) pair on the grid v in [v_min, v_max],
w in [w_min, w_max] at the given resolutions (231 pairs for the paper's grid). Each
candidate is rolled out with unicycle kinematics for ``horizon`` seconds and a candidate is
dropped when its trajectory is (almost) covered by a trajectory of *another*
linear-velocity group. What survives is the discrete action space of the Q-network.

How we read the ambiguous parts of Algorithm 1 (all deterministic):

* **Rollout.** Forward Euler from the origin with heading 0:
  ``x += v cos(th) dt; y += v sin(th) dt; th += w dt``. The pseudocode's
  ``while t <= T_pre`` with ``t += 0.01`` runs 100 times in double precision (the sum
  reaches 1.0000000000000007), so a trajectory is the ``round(horizon / dt)`` states
  *after* each step (t = dt ... horizon). The shared start point is not stored, so it
  never counts as overlap.
* **Groups.** Trajectories are grouped by linear velocity; trajectory i is in group
  ``i // group_trajectory_number`` (line 2), i.e. by its v index.
* **Overlap test (lines 15-26).** For trajectory i and every trajectory j of a different
  group, separately (``p_data`` holds the one trajectory j, and the point counter is
  reset for every j): count the points of i whose nearest point of j is closer than
  ``overlap_radius`` (strict ``<``, line 22). Drop i when, for some such j, the count
  exceeds ``overlap_threshold`` times the number of points of i (strict ``>``, line 25).
  Line 26 stores ``k`` (the point index); that is a typo for ``i``, the trajectory.
* **Simultaneous removal.** j runs over *all* trajectories, removed or not (the
  pseudocode never skips removed ones), so the result does not depend on visiting order.
* **Every group is tested and kept unless removed.** Lines 15 and 27 loop to
  ``length - group_trajectory_number``, which would skip the v_max group in the test and
  then also leave it out of ``preserve_index_vector`` (dropping the fastest actions
  altogether). We read that as an off-by-one and test every group, so the rule is exactly
  the text's "drop a trajectory when more than 95 % of its points lie within 0.05 m of a
  trajectory from another group". For the paper's grid this gives the same set as
  testing all groups but the last and keeping the last.

Result for the paper's grid: **21 of 231 actions are kept, all at v = v_max = 1.0 m/s**
(w = -1.0 ... 1.0). Every trajectory with v < v_max is 100 % covered by a longer one of
similar curvature (a slower arc is almost a prefix of a faster arc), while a v_max
trajectory is at most 95 of 100 points covered. Three of them (w = -1, 0, 1) sit exactly
at 95/100 and survive only because the test is strict (``>=`` would keep 18). The literal
loop bounds would instead keep nothing. Also note that
the v = 0 group (turning on the spot) is a single point at the origin for every w, so it
is always covered by the next group and never survives: there is no stop action.

**A second reading, ``reading="fastest_first"``** (the default, `LatticeConfig.reading`):
the groups are pruned one at a time from the fastest down, and a candidate is dropped only
when a trajectory *already kept* (of a faster group) covers it by the same test. The v_max
group is kept whole; a slower arc goes when a kept faster arc of similar curvature covers
it, and stays when it turns tighter than any kept faster arc can (curvature w / v beyond
w_max / v_max). That keeps several speeds, with tighter turns at low speed, which the
simultaneous reading cannot: a set that "covers the vehicle's possible motion trajectories
while maintaining diversity". For the paper's grid it keeps 27 actions: the 21 at 1.0 m/s
and w = +-1 at 0.8, 0.6 and 0.4 m/s (turn radius v / |w| down to 0.4 m instead of 1 m; 4
speeds). A slower arc that turns no tighter than a faster one is still a near-prefix of it,
so driving straight stays at v_max in both readings. `python -m terranav_jax.actions
--reading fastest_first --plot fig4.png` draws it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import numpy as np
from scipy.spatial import cKDTree  # scipy ships with jax


@dataclasses.dataclass(frozen=True)
class LatticeConfig:
    """Algorithm 1's inputs (line 1 and the Input line); defaults are the paper's."""

    v_min: float = 0.0
    v_max: float = 1.0
    v_res: float = 0.1
    w_min: float = -1.0
    w_max: float = 1.0
    w_res: float = 0.1
    horizon: float = 1.0  # T_pre, seconds
    dt: float = 0.01
    overlap_radius: float = 0.05  # metres
    overlap_threshold: float = 0.95  # fraction of a trajectory's points
    # "fastest_first" (the default): groups pruned fastest first, only kept arcs cover;
    # "simultaneous": every candidate tested against all others (Algorithm 1 as written; module doc)
    reading: str = "fastest_first"

    def __post_init__(self):
        if self.reading not in READINGS:
            raise ValueError(f"reading: must be one of {list(READINGS)}, got {self.reading!r}")


READINGS = ("simultaneous", "fastest_first")


def _grid(lo: float, hi: float, res: float) -> np.ndarray:
    """lo, lo+res, ..., hi built from integer steps (no float drift), rounded to 1e-9."""
    n = int(round((hi - lo) / res)) + 1
    return np.round(lo + res * np.arange(n), 9)


def candidate_actions(cfg: LatticeConfig = LatticeConfig()) -> np.ndarray:
    """All (v, w) candidates, (G * W, 2) float64, v-major: row i is in v-group i // W."""
    v = _grid(cfg.v_min, cfg.v_max, cfg.v_res)
    w = _grid(cfg.w_min, cfg.w_max, cfg.w_res)
    vv, ww = np.meshgrid(v, w, indexing="ij")
    return np.stack([vv.ravel(), ww.ravel()], axis=-1)


def rollout(actions: np.ndarray, horizon: float, dt: float) -> np.ndarray:
    """Forward-Euler unicycle positions after each step, (len(actions), steps, 2) float64."""
    steps = int(round(horizon / dt))
    v, w = actions[:, :1], actions[:, 1:]
    heading_before_step = w * dt * np.arange(steps)  # th_k used for step k+1
    x = np.cumsum(v * np.cos(heading_before_step) * dt, axis=1)
    y = np.cumsum(v * np.sin(heading_before_step) * dt, axis=1)
    return np.stack([x, y], axis=-1)


def candidate_trajectories(cfg: LatticeConfig = LatticeConfig()):
    """(actions (T, 2), trajectories (T, steps, 2), group ids (T,)) for every candidate."""
    actions = candidate_actions(cfg)
    group_size = len(_grid(cfg.w_min, cfg.w_max, cfg.w_res))  # group_trajectory_number
    groups = np.arange(len(actions)) // group_size
    return actions, rollout(actions, cfg.horizon, cfg.dt), groups


def covered_counts(trajectories: np.ndarray, radius: float) -> np.ndarray:
    """counts[i, j] = points of trajectory i closer than `radius` to some point of j.

    One k-d tree per trajectory j (the pseudocode's ``Kdtree.setInputCloud(p_data)``),
    queried with every point of every trajectory.
    """
    num, steps = trajectories.shape[:2]
    all_points = trajectories.reshape(-1, 2)
    counts = np.empty((num, num), dtype=np.int64)
    for j in range(num):
        nearest, _ = cKDTree(trajectories[j]).query(all_points, distance_upper_bound=radius, workers=-1)
        counts[:, j] = (nearest < radius).reshape(num, steps).sum(1)
    return counts


def overlap_keep_mask(
    trajectories: np.ndarray, groups: np.ndarray, radius: float, threshold: float
) -> np.ndarray:
    """Algorithm 1 lines 15-29: True where no other-group trajectory covers > threshold."""
    return _keep_from_counts(covered_counts(trajectories, radius), groups, trajectories.shape[1], threshold)


def _keep_from_counts(counts, groups, steps: int, threshold: float) -> np.ndarray:
    other_group = groups[:, None] != groups[None, :]
    return ~np.any((counts > threshold * steps) & other_group, axis=1)


def _keep_fastest_first(counts, groups, steps: int, threshold: float) -> np.ndarray:
    """The fastest_first reading: group by group from the fastest, a candidate stays unless a
    trajectory kept so far (all of faster groups) covers more than `threshold` of it."""
    keep = np.zeros(len(groups), bool)
    covers = counts > threshold * steps
    for g in np.unique(groups)[::-1]:
        members = groups == g
        keep[members] = ~np.any(covers[members][:, keep], axis=1)
    return keep


@functools.lru_cache(maxsize=16)
def lattice_cover_counts(cfg: LatticeConfig = LatticeConfig()) -> np.ndarray:
    """`covered_counts` of `candidate_trajectories(cfg)`, cached (read-only)."""
    counts = covered_counts(candidate_trajectories(cfg)[1], cfg.overlap_radius)
    counts.setflags(write=False)  # shared by the cache: callers must not mutate it
    return counts


@functools.lru_cache(maxsize=16)
def keep_mask(cfg: LatticeConfig = LatticeConfig()) -> np.ndarray:
    """(T,) bool over `candidate_actions(cfg)`: which candidates Algorithm 1 keeps. Cached."""
    _, trajectories, groups = candidate_trajectories(cfg)
    rule = _keep_fastest_first if cfg.reading == "fastest_first" else _keep_from_counts
    keep = rule(lattice_cover_counts(dataclasses.replace(cfg, reading="simultaneous")), groups,
                trajectories.shape[1], cfg.overlap_threshold)
    keep.setflags(write=False)
    return keep


def lattice_actions(cfg: LatticeConfig = LatticeConfig()) -> np.ndarray:
    """The pruned action space A_s: (A, 2) float32 (v, w), v-major order. Cached per cfg."""
    return candidate_actions(cfg)[keep_mask(cfg)].astype(np.float32)


def plot_lattice(cfg: LatticeConfig, path: str) -> int:
    """Fig. 4: every candidate trajectory (left) beside the kept ones (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    actions, trajectories, _ = candidate_trajectories(cfg)
    keep = keep_mask(cfg)
    colour = plt.cm.viridis((actions[:, 0] - cfg.v_min) / max(cfg.v_max - cfg.v_min, 1e-9))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharex=True, sharey=True)
    panels = ((axes[0], np.ones(len(actions), bool), "all candidates"), (axes[1], keep, "kept by Algorithm 1"))
    for ax, show, label in panels:
        for traj, c in zip(trajectories[show], colour[show]):
            ax.plot(np.r_[0.0, traj[:, 0]], np.r_[0.0, traj[:, 1]], color=c, lw=1)
        on_the_spot = show & (actions[:, 0] == 0)
        if on_the_spot.any():  # v = 0 trajectories are a single point: mark it
            ax.plot(0, 0, "o", color=colour[on_the_spot][0], ms=6, label=f"v = 0 (x{int(on_the_spot.sum())})")
            ax.legend(loc="upper left")
        ax.set_title(f"{label}: {int(show.sum())} of {len(actions)} actions")
        ax.set_xlabel("x (m), vehicle forward")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y (m), vehicle left")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(cfg.v_min, cfg.v_max))
    fig.colorbar(sm, ax=axes, label="linear velocity v (m/s)", shrink=0.8)
    fig.suptitle(
        f"Lattice action space ({cfg.reading} reading): {cfg.horizon:g} s rollouts, dt {cfg.dt:g} s, "
        f"overlap radius {cfg.overlap_radius:g} m, threshold {cfg.overlap_threshold:g}"
    )
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return int(keep.sum())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Algorithm 1: lattice-graph action pruning.")
    parser.add_argument("--plot", metavar="PNG", help="write Fig. 4 (all vs kept trajectories)")
    parser.add_argument("--list", action="store_true", help="print the kept (v, w) pairs")
    parser.add_argument("--reading", choices=READINGS, default="fastest_first",
                        help="how Algorithm 1 is read (module doc; default %(default)s)")
    args = parser.parse_args(argv)
    cfg = LatticeConfig(reading=args.reading)
    kept = lattice_actions(cfg)
    if args.plot:
        plot_lattice(cfg, args.plot)
        print(f"wrote {args.plot}")
    if args.list:
        for v, w in kept:
            print(f"{v:.1f} {w:+.1f}")
    print(f"kept {len(kept)} of {len(candidate_actions(cfg))} candidate actions")


if __name__ == "__main__":
    main()
