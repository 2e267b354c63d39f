"""Algorithm 1 (lattice-graph action pruning): rollout, overlap rule, hand-worked grids."""

import numpy as np
import pytest

from terranav_jax import actions as lattice
from terranav_jax.actions import LatticeConfig


def test_candidates_are_the_papers_231_pairs_v_major():
    cfg = LatticeConfig()
    acts, trajectories, groups = lattice.candidate_trajectories(cfg)
    assert acts.shape == (231, 2) and trajectories.shape == (231, 100, 2)
    np.testing.assert_allclose(np.unique(acts[:, 0]), np.round(np.arange(11) * 0.1, 9))
    np.testing.assert_allclose(np.unique(acts[:, 1]), np.round(np.arange(-10, 11) * 0.1, 9))
    # row i belongs to v-group i // 21 (Algorithm 1 line 2)
    np.testing.assert_array_equal(groups, np.repeat(np.arange(11), 21))
    np.testing.assert_allclose(acts[groups == 3, 0], 0.3)


def test_rollout_is_euler_unicycle_after_each_step():
    # one step of v = 1 from the origin lands at (v dt, 0); straight lines reach v * horizon
    traj = lattice.rollout(np.array([[1.0, 0.0], [0.5, 0.0], [0.0, 1.0]]), horizon=1.0, dt=0.01)
    np.testing.assert_allclose(traj[0, 0], [0.01, 0.0])
    np.testing.assert_allclose(traj[0, -1], [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(traj[1, -1], [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(traj[2], 0.0)  # turning on the spot never leaves the origin
    # an arc (v=1, w=1) ends within Euler error of the exact circle of radius 1 at 1 rad
    arc = lattice.rollout(np.array([[1.0, 1.0]]), 1.0, 0.01)[0, -1]
    np.testing.assert_allclose(arc, [np.sin(1.0), 1 - np.cos(1.0)], atol=5e-3)


def test_hand_case_v0_group_is_covered_by_the_v01_group():
    # v in {0, 0.1}, w in {-0.1, 0, 0.1}, 1 s at dt 0.01 -> 100 points per trajectory.
    # v = 0: all 100 points sit at the origin. Every v = 0.1 trajectory's first point is
    #   (0.001, ~0) m from it, so 100/100 points are within 0.05 m -> all three dropped.
    # v = 0.1: point k is ~0.001 k m from the origin, so only k <= 50 can be within 0.05 m
    #   of the (origin-only) v = 0 trajectories: at most 50/100 <= 95 % -> all three kept.
    cfg = LatticeConfig(v_min=0.0, v_max=0.1, w_min=-0.1, w_max=0.1)
    _, trajectories, groups = lattice.candidate_trajectories(cfg)
    counts = lattice.covered_counts(trajectories, cfg.overlap_radius)
    assert (counts[:3, 3:] == 100).all()
    assert counts[3:, :3].max() <= 50
    np.testing.assert_allclose(lattice.lattice_actions(cfg), [[0.1, -0.1], [0.1, 0.0], [0.1, 0.1]], atol=1e-7)


def test_hand_case_slow_arcs_are_covered_by_the_faster_straight_line():
    # v in {0.1, 0.2}, w in {-1, 0, 1}, 1 s.
    # (0.1, 0): a prefix of the (0.2, 0) straight line -> 100 % covered -> dropped.
    # (0.1, +-1): circle of radius 0.1 through 1 rad; its farthest point from the x axis is
    #   the end, |y| = 0.1 (1 - cos 1) = 0.046 m < 0.05 (the line's points are 2 mm apart,
    #   sqrt(0.046^2 + 0.001^2) = 0.0460), so the (0.2, 0) line covers 100 % -> dropped.
    # (0.2, 0): the (0.1, 0) line ends at x = 0.1, so only points x = 0.002 k < 0.15
    #   (k <= 74) are covered: 74 % -> kept. (0.2, +-1) reaches 0.2 m of arc, ~twice as far
    #   as anything at v = 0.1, so well under 95 % -> kept.
    cfg = LatticeConfig(v_min=0.1, v_max=0.2, w_min=-1.0, w_max=1.0, w_res=1.0)
    _, trajectories, _ = lattice.candidate_trajectories(cfg)
    counts = lattice.covered_counts(trajectories, cfg.overlap_radius)
    straight_fast = 4  # rows: (0.1,-1) (0.1,0) (0.1,1) (0.2,-1) (0.2,0) (0.2,1)
    np.testing.assert_array_equal(counts[:3, straight_fast], 100)
    assert counts[straight_fast, 1] == 74
    assert counts[3:, :3].max() < 95
    np.testing.assert_allclose(lattice.lattice_actions(cfg), [[0.2, -1.0], [0.2, 0.0], [0.2, 1.0]], atol=1e-7)


def _line(x_values):
    return np.stack([x_values, np.zeros_like(x_values)], axis=-1)


def test_overlap_rule_is_strictly_more_than_the_threshold_and_only_across_groups():
    # a: 100 points on the x axis at 1, 2, ..., 100; b = a's first n_covered points (its
    # last point repeated to 100 points). 95/100 of a covered is not "more than 95 %"
    # (kept), 96/100 is (dropped). The copy of a in a's own group never removes it; b's
    # points all lie on a's, so b is always dropped.
    a = _line(np.arange(1.0, 101.0))
    for n_covered, a_kept in [(95, True), (96, False)]:
        b = _line(np.minimum(np.arange(1.0, 101.0), float(n_covered)))
        trajectories = np.stack([a, a.copy(), b])
        keep = lattice.overlap_keep_mask(trajectories, np.array([0, 0, 1]), radius=0.05, threshold=0.95)
        np.testing.assert_array_equal(keep, [a_kept, a_kept, False])
    same_group = lattice.overlap_keep_mask(np.stack([a, a.copy()]), np.array([0, 0]), 0.05, 0.95)
    np.testing.assert_array_equal(same_group, [True, True])


def test_radius_test_is_strict():
    # a point exactly at the radius (0.5 with binary-exact values) does not count as covered
    a, b = _line(np.array([0.0])), _line(np.array([0.5]))
    counts = lattice.covered_counts(np.stack([a, b]), radius=0.5)
    assert counts[0, 1] == 0 and counts[0, 0] == 1


def test_paper_grid_keeps_21_full_speed_actions():
    # Pins the documented reading: every v < 1 trajectory is fully covered by a longer one,
    # v = 1 trajectories are at most 95/100 covered and survive.
    cfg = LatticeConfig(reading="simultaneous")
    acts, trajectories, groups = lattice.candidate_trajectories(cfg)
    counts = lattice.lattice_cover_counts(cfg)  # cached: lattice_actions reuses it
    best_cover = np.where(groups[:, None] != groups[None, :], counts, -1).max(1)
    assert (best_cover[groups < 10] == 100).all() and best_cover[groups == 10].max() == 95
    kept = lattice.lattice_actions(cfg)
    assert kept.dtype == np.float32 and kept.shape == (21, 2)
    np.testing.assert_allclose(kept[:, 0], 1.0)
    np.testing.assert_allclose(kept[:, 1], np.arange(-10, 11) * 0.1, atol=1e-6)
    np.testing.assert_array_equal(lattice.lattice_actions(LatticeConfig(reading="simultaneous")), kept)  # deterministic


def test_fastest_first_reading_keeps_tight_slow_turns_only_kept_arcs_cover():
    """fastest_first: the v_max group whole, and a slower candidate kept exactly when no kept
    faster trajectory covers more than 95 % of it (checked against the cover counts)."""
    cfg = LatticeConfig(reading="fastest_first")
    acts, trajectories, groups = lattice.candidate_trajectories(cfg)
    keep = lattice.keep_mask(cfg)
    assert keep[groups == groups.max()].all()
    covers = lattice.lattice_cover_counts(LatticeConfig(reading="simultaneous")) > 0.95 * trajectories.shape[1]
    for i in np.flatnonzero(groups < groups.max()):
        by_kept_faster = covers[i] & keep & (groups > groups[i])
        assert keep[i] == (not by_kept_faster.any()), acts[i]
    kept = lattice.lattice_actions(cfg)
    speeds = np.unique(kept[:, 0])
    assert len(speeds) >= 2 and kept.shape == (27, 2)
    slow = kept[kept[:, 0] < 1.0]
    np.testing.assert_allclose(np.abs(slow[:, 1]), 1.0)  # the slower ones turn tighter than any 1 m/s arc
    assert set(map(tuple, lattice.lattice_actions(LatticeConfig(reading="simultaneous")))) < set(map(tuple, kept))
    np.testing.assert_array_equal(lattice.lattice_actions(), kept)  # the default reading
    with pytest.raises(ValueError, match="reading"):
        LatticeConfig(reading="sideways")


def test_cached_mask_is_read_only():
    mask = lattice.keep_mask(LatticeConfig(v_min=0.1, v_max=0.2, w_res=1.0))
    with pytest.raises(ValueError):
        mask[0] = True


def test_cli_writes_the_plot_and_prints_the_count(tmp_path, capsys):
    out = tmp_path / "fig4.png"
    lattice.main(["--plot", str(out)])  # the default reading, fastest first
    assert out.stat().st_size > 10_000
    assert "kept 27 of 231" in capsys.readouterr().out
    lattice.main(["--reading", "simultaneous", "--plot", str(out)])
    assert "kept 21 of 231" in capsys.readouterr().out
