"""The solvability oracle (terranav_jax.report.feasibility) on hand-made worlds: an open field
gives the straight line, a wall of pits and boulders across the field gives no way, a gap in it
a longer way through the gap, and clearance closes a gap narrower than twice itself."""

import numpy as np
import pytest

from terranav_jax.report.feasibility import BOULDERS, PITS, feasibility, main, shortest_way

HALF, RES = 10.0, 0.25


def world(discs=(), boxes=()):
    """One episode: start (-8, 0) facing +x, goal (8, 0); discs (kind, x, y, radius) of at most 8
    per kind; boxes (x, y, half side)."""
    features = np.zeros((1, 4, 8, 6), np.float32)
    used = {BOULDERS: 0, PITS: 0}
    for kind, x, y, r in discs:
        features[0, kind, used[kind]] = (x, y, r, 0.5, 1.0, 1.0)
        used[kind] += 1
    pos, size = np.zeros((1, 10, 3)), np.zeros((1, 10, 3))
    kind, active = np.zeros((1, 10), int), np.zeros((1, 10), bool)
    for j, (x, y, h) in enumerate(boxes):
        pos[0, j], size[0, j], kind[0, j], active[0, j] = (x, y, 0.5), (h, h, 0.5), 1, True
    return {"features": features, "obstacle_pos": pos, "obstacle_size": size, "obstacle_kind": kind,
            "obstacle_active": active, "start": np.array([[-8.0, 0.0, 0.0]]), "goal": np.array([[8.0, 0.0]])}


# a wall across x = 0 from y = -10 to 10: discs of radius 1 every 1.5 m, alternating pits and boulders
WALL = [((PITS, BOULDERS)[j % 2], 0.0, -9.75 + 1.5 * j, 1.0) for j in range(14)]


def test_an_open_field_gives_the_straight_line():
    out = feasibility(world(), clearance=0.45, resolution=RES, half=HALF)
    assert out["way"].tolist() == [True]
    np.testing.assert_allclose(out["length"], 16.0)
    np.testing.assert_allclose(out["detour"], 1.0)


def test_a_wall_of_pits_and_boulders_leaves_no_way_and_a_gap_opens_one():
    assert shortest_way(world(WALL), 0, clearance=0.45, resolution=RES, half=HALF) is None
    gap = [d for d in WALL if not 3.0 < d[2] < 6.5]  # 3 discs out: a gap of ~3.5 m at y ~ 4.75
    length = shortest_way(world(gap), 0, clearance=0.45, resolution=RES, half=HALF)
    assert length is not None and 2 * np.hypot(8.0, 4.75) - 0.5 < length < 2 * np.hypot(8.0, 4.75) * 1.09
    # a box in the gap closes it
    assert shortest_way(world(gap, boxes=[(0.0, 4.75, 1.5)]), 0, clearance=0.45, resolution=RES, half=HALF) is None


def test_clearance_closes_a_gap_narrower_than_twice_itself():
    one_out = [d for j, d in enumerate(WALL) if j != 9]  # the pit at y = 3.75 out: discs at 2.25 and 5.25
    # the gap between the two neighbours' rims is 3.0 - 2 x 1.0 = 1.0 m wide
    assert shortest_way(world(one_out), 0, clearance=0.3, resolution=RES, half=HALF) is not None
    assert shortest_way(world(one_out), 0, clearance=0.6, resolution=RES, half=HALF) is None


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--scenario", "flat_open", "--clearance", "-1"])
    assert e.value.code == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["--scenario", "flat_open", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith(f"feasibility: {bad}: not an evaluation JSON")
