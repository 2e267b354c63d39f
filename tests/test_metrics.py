"""The paper's metrics (IV-B-2) and training-curve statistics on hand-made records."""

import math

import numpy as np
import pytest

from terranav_jax import metrics as M

# Four hand-made episodes (control_dt 0.1 s):
#   0 success,   return 500, 100 steps, 9 m  -> speed 0.9
#   1 collision, return -150, 50 steps, 4 m  -> speed 0.8
#   2 overturn,  return -20,  20 steps, 1 m  -> speed 0.5
#   3 success,   return 700,  80 steps, 7 m  -> speed 0.875
ROWS = [
    dict(success=True, episode_return=500.0, episode_length=100, travelled=9.0),
    dict(collision=True, episode_return=-150.0, episode_length=50, travelled=4.0),
    dict(overturn=True, episode_return=-20.0, episode_length=20, travelled=1.0),
    dict(success=True, episode_return=700.0, episode_length=80, travelled=7.0),
]


def test_seven_metrics_by_hand():
    m = M.episode_metrics(ROWS, control_dt=0.1)
    assert m["episodes"] == 4
    assert m["success_rate"] == pytest.approx(0.5)
    assert m["overturn_rate"] == pytest.approx(0.25)
    assert m["collision_rate"] == pytest.approx(0.25)
    assert m["avg_speed_mps"] == pytest.approx((0.9 + 0.8 + 0.5 + 0.875) / 4)
    assert m["avg_success_distance_m"] == pytest.approx(8.0)
    assert m["single_step_reward"] == pytest.approx(1030.0 / 250.0)
    assert m["avg_episode_reward"] == pytest.approx(257.5)
    assert m["timeout_rate"] == 0.0 and m["blowup_rate"] == 0.0
    assert m["avg_episode_length_steps"] == pytest.approx(62.5)
    assert set(M.METRIC_KEYS) <= set(m)


def test_rows_and_columns_agree_and_control_dt_scales_speed():
    cols = {k: [r.get(k, False) for r in ROWS] for k in ("success", "collision", "overturn")}
    cols.update({k: [r[k] for r in ROWS] for k in ("episode_return", "episode_length", "travelled")})
    assert M.episode_metrics(cols) == M.episode_metrics(ROWS)
    slow = M.episode_metrics(ROWS, control_dt=0.2)
    assert slow["avg_speed_mps"] == pytest.approx(M.episode_metrics(ROWS)["avg_speed_mps"] / 2)


def test_no_success_gives_none_distance_and_empty_set():
    m = M.episode_metrics([dict(timeout=True, episode_return=-5.0, episode_length=10, travelled=2.0)])
    assert m["avg_success_distance_m"] is None
    assert m["timeout_rate"] == 1.0
    assert m["single_step_reward"] == pytest.approx(-0.5)
    empty = M.episode_metrics({"episode_return": [], "episode_length": [], "travelled": []})
    assert empty["episodes"] == 0 and empty["success_rate"] is None


def test_bad_records_name_the_field():
    with pytest.raises(KeyError, match="travelled"):
        M.episode_metrics([dict(episode_return=1.0, episode_length=1)])
    with pytest.raises(ValueError, match="success"):
        M.episode_metrics({"success": [1, 0], "episode_return": [1.0], "episode_length": [1], "travelled": [0.0]})


def test_smooth_is_a_trailing_mean():
    np.testing.assert_allclose(M.smooth([0.0, 2.0, 4.0, 6.0], 2), [0.0, 1.0, 3.0, 5.0])
    np.testing.assert_allclose(M.smooth([0.0, 3.0, 6.0], 3), [0.0, 1.5, 3.0])
    np.testing.assert_allclose(M.smooth([1.0, 5.0], 1), [1.0, 5.0])


def test_convergence_of_a_step_curve():
    r = [0.0] * 10 + [100.0] * 10
    c = M.convergence(r, window=1, tail=0.1, tol=0.1)
    assert c["episode"] == 10 and c["value"] == pytest.approx(100.0)
    assert c["level"] == pytest.approx(100.0) and c["band"] == pytest.approx(10.0)


def test_convergence_tolerates_noise_within_the_band():
    r = [0, 0, 0, 0, 100, 90, 110, 100, 95, 105]
    c = M.convergence(r, window=1, tail=0.2, tol=0.1)  # L = 100, band = 11
    assert c["episode"] == 4
    assert c["value"] == pytest.approx(100.0)


def test_a_curve_that_falls_at_the_end_has_not_converged():
    c = M.convergence([0.0] * 10 + [100.0] * 9 + [0.0], window=1, tail=0.1, tol=0.1)
    assert c["episode"] is None and c["value"] is None


def test_training_progress_table_vi_row():
    r = np.arange(10) * 10.0
    s = M.training_progress(r, span=(0, 5), window=1)
    assert (s["min"], s["max"], s["start"], s["end"], s["delta"]) == (0.0, 50.0, 0.0, 50.0, 50.0)
    assert s["span_complete"] and s["span_episodes"] == 6
    full = M.training_progress(r, window=1)  # span 0-600 with only 10 episodes
    assert not full["span_complete"] and full["end"] == 90.0 and full["delta"] == 90.0
    smoothed = M.training_progress(r, span=(0, 5), window=2)
    assert smoothed["start"] == 0.0 and smoothed["end"] == pytest.approx(45.0)


def test_wall_time_and_convergence_time():
    np.testing.assert_allclose(M.wall_time_at([5, 15, 30], [10, 20], [5.0, 12.0]), [2.5, 8.5, 12.0])
    r = [0.0] * 10 + [100.0] * 10
    its = np.arange(20) + 1  # episode i ends at iteration i + 1
    t = M.convergence_time_s(its, r, [10, 20], [5.0, 12.0], window=1)
    assert t == pytest.approx(5.0 + 0.1 * 7.0)  # convergence episode 10 ends at iteration 11
    assert M.convergence_time_s(its, [0.0] * 19 + [100.0], [10, 20], [5.0, 12.0], window=1) is None
    assert not math.isnan(t)


def test_a_curve_still_moving_inside_the_final_window_has_not_converged():
    # final window (25% = 5 episodes) a clean ramp [60 .. 100]: no noise about its line, so
    # band = 10 % of the range = 10 around L = 80; 60 and 100 are outside: still rising
    r = [0.0] * 15 + [60.0, 70.0, 80.0, 90.0, 100.0]
    assert M.convergence(r, window=1, tail=0.25, tol=0.1)["episode"] is None
    assert M.convergence([0.0] * 15 + [100.0] * 5, window=1, tail=0.25, tol=0.1)["episode"] == 15


def test_a_noisy_plateau_converges(monkeypatch):
    """Many envs: returns of successes (~1000) and failures (~-100) mixed. A 20-episode mean of
    a constant-rate plateau moves by more than 10 % of the curve's range, so a band of 10 %
    alone is left by a curve that has stopped improving; the band is at least three standard
    errors of a window's mean (noise about the tail's own line)."""
    rng = np.random.default_rng(0)
    rise = np.where(rng.random(300) < np.linspace(0.0, 0.8, 300), 1000.0, -100.0)
    plateau = np.where(rng.random(700) < 0.8, 1000.0, -100.0) + rng.normal(0, 20, 700)
    r = np.concatenate([rise, plateau])
    c = M.convergence(r)  # window 20, tail 10 %, tol 10 %
    assert c["episode"] is not None and 150 <= c["episode"] <= 900, c  # in the plateau, before the tail
    assert c["value"] == pytest.approx(0.8 * 1000 - 0.2 * 100, abs=40)
    assert c["band"] > 0.1 * (M.smooth(r).max() - M.smooth(r).min())  # the noise set it
    monkeypatch.setattr(M, "NOISE_Z", 0.0)
    old = M.convergence(r)["episode"]  # 10 % of the range alone: left by the noise until late
    assert old is None or old > c["episode"], (old, c["episode"])
    monkeypatch.undo()
    still = np.concatenate([rise, np.where(rng.random(700) < np.linspace(0.0, 1.0, 700) ** 4, 1000.0, -100.0)])
    assert M.convergence(still)["episode"] is None  # still rising through its last 10 %: none
    np.testing.assert_allclose(M.tail_line([1.0, 2.0, 3.0, 4.0]), (3.0, 0.0), atol=1e-9)  # a line: no noise
