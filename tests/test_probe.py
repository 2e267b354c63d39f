"""The feature probe's pure parts (terranav_jax.report.probe): the pit-ahead label on a hand-made
world, the rank AUC, and the logistic probe on features that do and do not carry the label.
(The rollout half drives the env and a trained network: run by its CLI, not here.)"""

import numpy as np
import pytest

from terranav_jax.report.probe import PITS, auc, fit_probe, main, pit_ahead


def one_pit(x, y, radius, aspect=1.0):
    features = np.zeros((4, 8, 6), np.float32)
    features[PITS, 0] = (x, y, radius, 0.8, aspect, 1.0)
    return features


def test_a_pit_is_ahead_only_within_reach_and_along_the_heading():
    f = one_pit(3.0, 0.0, 1.0)  # rim at x = 2 on the x axis
    xy = np.zeros((5, 2), np.float32)
    yaw = np.array([0.0, 0.0, np.pi, np.pi / 2, 0.3], np.float32)
    reach = np.array([2.5, 1.5, 2.5, 2.5, 2.5])
    got = [bool(pit_ahead(f, xy[i], yaw[i], float(reach[i]))) for i in range(5)]
    # facing it, rim within 2.5 m; rim beyond 1.5 m; facing away; facing across; 0.3 rad off: the
    # ray passes 0.3 * 2.5 ~ 0.74 m off the x axis at 2.5 m, inside the pit's 1 m radius
    assert got == [True, False, False, False, True]
    inactive = f.copy()
    inactive[PITS, 0, 5] = 0.0
    assert not bool(pit_ahead(inactive, xy[0], yaw[0], 2.5))


def test_pit_ahead_takes_a_batch_of_poses():
    f = one_pit(0.0, 3.0, 1.0)  # rim at y = 2
    xy = np.array([[0.0, 0.0], [0.0, -5.0], [5.0, 0.0]], np.float32)
    yaw = np.array([np.pi / 2, np.pi / 2, np.pi / 2], np.float32)
    assert np.asarray(pit_ahead(f, xy, yaw, 2.5)).tolist() == [True, False, False]


def test_auc_ranks_and_ties():
    y = np.array([0, 0, 1, 1], bool)
    assert auc([0.1, 0.2, 0.8, 0.9], y) == 1.0
    assert auc([0.9, 0.8, 0.2, 0.1], y) == 0.0
    assert auc([0.5, 0.5, 0.5, 0.5], y) == 0.5  # all tied: no information
    assert auc([0.1, 0.5, 0.5, 0.9], y) == pytest.approx(0.875)  # one tie across the classes: half a pair
    assert np.isnan(auc([0.1, 0.2], [True, True]))


def test_the_probe_finds_a_linear_trace_and_not_a_missing_one():
    rng = np.random.default_rng(0)
    n, dim = 2000, 16
    y = rng.random(n) < 0.1  # rare positives, as pits ahead are
    noise = rng.normal(size=(n, dim)).astype(np.float32)
    carries = noise.copy()
    carries[:, 3] += 3.0 * y  # one feature shifts with the label
    train = np.arange(n) < 1500
    a, bal = fit_probe(carries, y, train)
    assert a > 0.95 and bal > 0.85
    a0, bal0 = fit_probe(noise, y, train)
    assert abs(a0 - 0.5) < 0.1 and abs(bal0 - 0.5) < 0.1


def test_bad_arguments_are_one_line_errors(capsys):
    with pytest.raises(SystemExit):
        main(["--checkpoint", "x", "--ahead", "one"])
    assert "--ahead" in capsys.readouterr().err.strip().splitlines()[-1]
    assert main(["--checkpoint", "/nonexistent/run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("probe: ") and "/nonexistent/run" in err[0]
