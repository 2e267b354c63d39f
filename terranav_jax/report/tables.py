"""The paper's Tables IV-VII: its numbers, and markdown with ours beside them.

Every cell of ours-vs-paper reads ``ours / paper``; a row without a run or evaluation says
``no run`` (or ``no eval``) in the cell.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from terranav_jax import metrics as M

# Table IV: convergence time (h), convergence value.
TABLE_IV = {
    "non_separated": ("Non-separated modality", 4.069, 555.2),
    "separated": ("Modality separation (ours)", 3.409, 947.2),
}

# Table V rows: (modality, scene title, scenario, protocol, setup text, network variant, paper success).
TABLE_V = [
    ("Pose", "Flat and Open Terrain Scenario", "flat_open", "random",
     "100 tests, randomly selected initial positions", "pose", 1.00),
    ("Image", "Flat Terrain Obstacle Scenario", "flat_obstacle", "fixed_seed",
     "100 tests with a fixed random seed", "pose", 0.14),
    ("Image", "Flat Terrain Obstacle Scenario", "flat_obstacle", "fixed_seed",
     "100 tests with a fixed random seed", "pose_image", 0.95),
    ("Point", "Rugged and Open Terrain Scenario", "rugged_open", "centreline",
     "fixed seed, 10 initial points along the centreline", "pose", 0.10),
    ("Point", "Rugged and Open Terrain Scenario", "rugged_open", "centreline",
     "fixed seed, 10 initial points along the centreline", "pose_point", 0.90),
]
TABLE_V_EPISODES = {"random": 100, "fixed_seed": 100, "centreline": 10}


class TableVRow(NamedTuple):
    modality: str  # the modality the row's stage adds
    scene_title: str
    scenario: str
    protocol: str
    setup: str
    variant: str  # the network evaluated (a stage of the curriculum)
    paper: float  # the paper's success rate


# Table V by key (`<variant>_<scenario>`, the reproduction plan's algorithm names)
TABLE_V_ROWS = {f"{r[5]}_{r[2]}": TableVRow(*r) for r in TABLE_V}
VARIANT_TITLES = {"pose": "Pose", "pose_image": "Pose+Image", "pose_point": "Pose+Point"}


def table_v_title(row: TableVRow) -> str:
    return f"{VARIANT_TITLES[row.variant]} on {row.scenario}"

# Table VI (flat_obstacle): min, max, start, end, delta, convergence episode, convergence value.
TABLE_VI = {
    "vgg16": ("VGG16", (-519.4, 660.4, -459.2, 553.2, 1012.4, 290, 573.8)),
    "resnet18": ("ResNet18", (-454.1, 1050, -454.1, 946.5, 1400.6, 578, 963.5)),
    "resnet50": ("ResNet50", (-499.6, 577.4, -366.7, 455, 821.7, 552, 531.6)),
    "difenet_no_lstm": ("DifeNet (without LSTM)", (-406.6, 1265, -406.6, 1250, 1656.6, 317, 1159)),
    "pose_image": ("DifeNet (Ours)", (-473.5, 1394, -473.5, 1350, 1823.5, 594, 1364)),
}
# The run names (`name:` of configs/baselines/*.yaml) that train each row's network with the
# baselines' shared budget; the report prefers them over other runs of the same network.
TABLE_VI_RUNS = {"vgg16": "baseline_vgg16", "resnet18": "baseline_resnet18", "resnet50": "baseline_resnet50",
                 "difenet_no_lstm": "baseline_difenet_no_lstm", "pose_image": "baseline_difenet"}
TABLE_VI_KEYS = ("min", "max", "start", "end", "delta", "convergence_episode", "convergence_value")
TABLE_VI_SCENARIO = "flat_obstacle"

# Table VII (scenes a-e): the seven metrics in METRIC_KEYS order.
TABLE_VII = {
    "laser_only": ("Laser-only", (0.3, 0.6, 0.1, 0.858, 16.910, -1.337, -1.360)),
    "rgb_only": ("RGB-only", (0.2, 0.5, 0.3, 0.8843, 17.476, -2.514, 130.976)),
    "pose_image": ("Pose+Image", (0.3, 0.6, 0.1, 0.936, 15.631, -0.030, 230.478)),
    "pose_point": ("Pose+Point", (0.6, 0.1, 0.3, 0.897, 26.269, 0.437, 405.95)),
    "pose_image_point": ("Pose+Image+Point", (0.9, 0.0, 0.1, 0.938, 22.140, 8.140, 1166.058)),
}
TABLE_VII_RUNS = {k: f"baseline_{k}" for k in TABLE_VII}  # configs/baselines/<key>.yaml
TABLE_VII_SCENARIO = "rugged_obstacle"  # the Table VII networks' training scene
NON_SEPARATED_RUNS = ("non_separated", "nonseparated", "non-separated")  # labels or run names (Table IV)
TEST_SCENES = {
    "test_a_boulders": "(a) boulders",
    "test_b_boulders_obstacles": "(b) boulders + obstacles",
    "test_c_pit": "(c) one pit",
    "test_d_pits_obstacles": "(d) pits + obstacles",
    "test_e_novel_pits": "(e) novel pits",
}
HELDOUT_PREFIX = "heldout_"  # configs/scenarios/heldout_*.yaml: the generalisation suite (never trained on)


def heldout_scenes() -> list[str]:
    """The shipped held-out scenes, by name."""
    from terranav_jax.env import shipped_scenarios

    return [n for n in shipped_scenarios() if n.startswith(HELDOUT_PREFIX)]


NETWORK_TITLES = {
    "pose": "Pose", "pose_image": "Pose+Image", "pose_point": "Pose+Point", "pose_image_point": "Pose+Image+Point",
    "difenet_no_lstm": "DifeNet (without LSTM)", "vgg16": "VGG16", "resnet18": "ResNet18", "resnet50": "ResNet50",
    "laser_only": "Laser-only", "rgb_only": "RGB-only", "straight": "Straight to goal (no learning)",
    "random": "Random actions (no learning)",
}


def fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    return f"{float(v):.{digits}f}"


def pct(v) -> str:
    return "n/a" if v is None else f"{100 * float(v):.0f}%"


def table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def pair(ours: str, paper: str) -> str:
    return f"{ours} / {paper}"


METRIC_DIGITS = {"success_rate": 2, "overturn_rate": 2, "collision_rate": 2, "avg_speed_mps": 3,
                 "avg_success_distance_m": 3, "single_step_reward": 3, "avg_episode_reward": 3}


def metric_cells(m: dict | None, paper: tuple | None, missing: str = "no eval") -> list[str]:
    cells = []
    for i, k in enumerate(M.METRIC_KEYS):
        p = fmt(paper[i], METRIC_DIGITS[k]) if paper is not None else "—"
        o = missing if m is None else fmt(m.get(k), METRIC_DIGITS[k])
        cells.append(pair(o, p))
    return cells
