"""`python -m terranav_jax.report`: a tiny fake run (CSVs written here) plus one real short
evaluation with the `straight` policy (4 envs, 20 steps: the same compiled shape as
tests/test_evaluate.py) -> REPORT.md with every figure file."""

import csv
import json

import numpy as np
import pytest
import yaml

from terranav_jax import evaluate as E
from terranav_jax import metrics as M
from terranav_jax.report import FIGURES, build_report
from terranav_jax.report import tables as T
from terranav_jax.report.__main__ import main as report_main
from terranav_jax.train.config import nest_stage

EPISODE_FIELDS = ["iteration", "env_steps", "env", "success", "collision", "overturn", "timeout", "out_of_bounds",
                  "blowup", "episode_return", "episode_length", "travelled"]


def _curve(n, lo, hi, mid, seed):
    rng = np.random.default_rng(seed)
    x = np.arange(n)
    return lo + (hi - lo) / (1 + np.exp(-(x - mid) / (n / 12))) + rng.normal(0, 40, n)


def _write_stage(d, returns, per_iter=4, wall_per_iter=0.5):
    d.mkdir(parents=True)
    with open(d / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EPISODE_FIELDS)
        for i, r in enumerate(returns):
            it = i // per_iter + 1
            w.writerow([it, it * per_iter, i % per_iter, int(r > 500), int(r < 0), 0, int(0 <= r <= 500), 0, 0,
                        f"{r:.4f}", 100, 12.0])
    n_it = len(returns) // per_iter + 1
    with open(d / "iterations.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "env_steps", "grad_steps", "episodes", "successes", "wall_s", "loss"])
        for it in range(1, n_it + 1):
            wall = f"{it * wall_per_iter:.1f}" if it % 10 == 0 or it == n_it else ""
            w.writerow([it, it * per_iter, it, per_iter, 0, wall, 0.1])
    (d / "done.json").write_text(json.dumps({"wall_s": n_it * wall_per_iter}))


@pytest.fixture(scope="module")
def fake_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cur = root / "curriculum-20260101-000000"
    stages = [
        dict(name="stage1_pose", scenario="flat_open", modalities=["pose"]),
        dict(name="stage2_image", scenario="flat_obstacle", modalities=["pose", "image"], freeze=["pose"],
             load={"pose": "stage1_pose"}),
        dict(name="stage4_full", scenario="rugged_obstacle", modalities=["pose", "image", "point"],
             freeze=["pose", "image", "point"], load={"pose": "stage1_pose"}),
    ]
    cur.mkdir()
    (cur / "config.yaml").write_text(yaml.safe_dump({"name": "curriculum", "stages": [nest_stage(s) for s in stages]}))
    for i, st in enumerate(stages):
        _write_stage(cur / st["name"], _curve(700, -450, 1300, 250, i))
    (cur / "stage1_pose" / "eval_final.json").write_text(json.dumps({"metrics": {"success_rate": 0.97,
                                                                                 "episodes": 100}}))
    other = root / "encoder-20260101-000000"
    other.mkdir()
    (other / "config.yaml").write_text(yaml.safe_dump({"name": "encoder", "stages": [nest_stage(
        dict(name="image", scenario="flat_obstacle", modalities=["pose", "image"], net={"image_encoder": "vgg16"}))]}))
    _write_stage(other / "image", _curve(650, -500, 600, 200, 7))
    return cur, other


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    out = tmp_path_factory.mktemp("evals") / "straight-flat_open.json"
    res = E.evaluate("flat_open", E.baseline_policy("straight"), 4, seed=0, protocol="fixed_seed",
                     overrides={"max_steps": 20})
    res.save(out)
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory, fake_runs, evaluation):
    cur, other = fake_runs
    out = tmp_path_factory.mktemp("report")
    return build_report([str(cur), str(other), str(evaluation)], out, video_frames=12), out


def test_every_figure_file_is_written(report):
    summary, out = report
    for name in FIGURES.values():
        path = out / name
        assert path.exists() and path.stat().st_size > 2000, name
    assert summary["video"] is not None, summary["video_note"]
    import imageio.v3 as iio

    frames = iio.imread(out / FIGURES["video"], index=None)
    assert frames.shape[0] == summary["video"]["frames"] >= 10
    assert frames.shape[1:3] == (240, 320)
    assert frames.std() > 5  # an image, not a blank buffer
    text = (out / "REPORT.md").read_text()
    for name in FIGURES.values():
        assert f"({name})" in text


def test_tables_have_our_numbers_beside_the_papers(report, fake_runs):
    _, out = report
    cur, other = fake_runs
    text = (out / "REPORT.md").read_text()
    for title in ("Table IV", "Table V", "Table VI", "Table VII"):
        assert title in text
    lines = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ")}
    # Table VI: the DifeNet row is the curriculum's pose_image stage on flat_obstacle
    r = np.loadtxt(cur / "stage2_image" / "episodes.csv", delimiter=",", skiprows=1, usecols=9)
    stats = M.training_progress(r)
    assert f"{stats['min']:.1f} / -473.5" in lines["DifeNet (Ours)"]
    assert f"{stats['convergence_episode']} / 594" in lines["DifeNet (Ours)"]
    assert "/ 290" in lines["VGG16"] and "no run" not in lines["VGG16"]
    assert "no run / -454.1" in lines["ResNet18"]  # missing rows say so in the cell
    # Table IV: the curriculum is the separated run; no non-separated run was given
    assert "no run / 4.069 h" in lines["Non-separated modality"]
    conv = M.convergence(np.loadtxt(cur / "stage4_full" / "episodes.csv", delimiter=",", skiprows=1, usecols=9))
    assert f"{conv['value']:.1f} / 947.2" in lines["Modality separation (ours)"]
    # Table V: the pose stage's trainer eval fills the flat_open row; Table VII rows have no run
    assert "97%† / 100%" in text
    assert "no run / 0.90" in lines["Pose+Image+Point"]
    assert "no run / 1166.058" in lines["Pose+Image+Point"]


def test_labels_pin_runs_to_rows_and_empty_report_still_builds(tmp_path, fake_runs):
    _, other = fake_runs
    summary = build_report([f"resnet18={other}"], tmp_path / "a", video=False)
    text = (tmp_path / "a" / "REPORT.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| ResNet18"))
    assert "no run" not in row and "/ 578" in row
    empty = build_report([], tmp_path / "b", video=False)
    assert set(empty["figures"]) >= {"fig4", "fig6", "fig7", "fig8"}
    assert "nothing" in (tmp_path / "b" / "REPORT.md").read_text()
    assert summary["runs"] == ["resnet18"]


def test_cli(tmp_path, evaluation, capsys):
    assert report_main([str(evaluation), "--out", str(tmp_path / "r"), "--no-video"]) == 0
    assert (tmp_path / "r" / "REPORT.md").exists()
    assert "fig8" in capsys.readouterr().out
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["evaluations"] == [str(evaluation)]


def test_paper_tables_are_complete():
    assert len(T.TABLE_V) == 5 and len(T.TABLE_VI) == 5 and len(T.TABLE_VII) == 5
    for _, row in T.TABLE_VII.values():
        assert len(row) == len(M.METRIC_KEYS)
    for _, row in T.TABLE_VI.values():
        assert len(row) == len(T.TABLE_VI_KEYS)


def _fake_run(root, name, stages, checkpoint=True):
    d = root / f"{name}-20260101-000000"
    d.mkdir()
    (d / "config.yaml").write_text(yaml.safe_dump({"name": name, "stages": [nest_stage(s) for s in stages]}))
    for i, st in enumerate(stages):
        _write_stage(d / st["name"], _curve(200, -400, 900, 80, i))
        if checkpoint:
            ck = d / st["name"] / "checkpoints" / "10"  # a complete checkpoint folder as orbax leaves it
            for item in ("params", "state", "meta"):
                (ck / item).mkdir(parents=True)
            (ck / "_CHECKPOINT_METADATA").write_text("{}")
    return d


def test_baseline_runs_fill_their_rows(tmp_path):
    """The configs/baselines/ runs (found by run name) win Tables VI and VII over other runs of the
    same network; the curriculum fills what no baseline run covers; Table IV finds nonseparated."""
    from terranav_jax.report.sections import _vii_rank, find_non_separated, section_v, table_vi_stages, table_vii_stages
    from terranav_jax.report.runs import Evaluation, collect

    img = dict(modalities=["pose", "image"], freeze=["pose"], load={"pose": "x"})
    cur = _fake_run(tmp_path, "curriculum", [
        dict(name="stage1_pose", scenario="flat_open", modalities=["pose"]),
        dict(name="stage2_image", scenario="flat_obstacle", **img),
        dict(name="stage4_full", scenario="rugged_obstacle", modalities=["pose", "image", "point"],
             freeze=["pose", "image", "point"])])
    runs_in = [cur]
    for name, scenario, extra in [("difenet", "flat_obstacle", {}), ("pose_image", "rugged_obstacle", {}),
                                  ("vgg16", "flat_obstacle", {"net": {"image_encoder": "vgg16"}})]:
        runs_in.append(_fake_run(tmp_path, f"baseline_{name}", [dict(name=f"baseline_{name}", scenario=scenario,
                                                                     **img, **extra)]))
    runs_in.append(_fake_run(tmp_path, "baseline_laser_only", [dict(
        name="baseline_laser_only", scenario="rugged_obstacle", modalities=["pose", "laser"], net={"use_lstm": False},
        freeze=["pose"], load={"pose": "x"})]))
    runs_in.append(_fake_run(tmp_path, "nonseparated", [dict(
        name="nonseparated", scenario="rugged_obstacle", modalities=["pose", "image", "point"])]))
    runs, _, problems = collect([str(p) for p in runs_in])
    assert not problems
    vi = table_vi_stages(runs)
    assert vi["pose_image"].run.name == "baseline_difenet"  # not the curriculum's stage 2 given first
    assert vi["vgg16"].run.name == "baseline_vgg16" and "resnet18" not in vi
    vii = table_vii_stages(runs)
    assert vii["pose_image"].run.name == "baseline_pose_image"  # trained on rugged_obstacle
    assert vii["laser_only"].run.name == "baseline_laser_only"
    assert vii["pose_image_point"].name == "stage4_full"  # no baseline run: the curriculum's final stage
    assert "rgb_only" not in vii and "pose_point" not in vii
    non, why = find_non_separated(runs)
    assert non.name == "nonseparated"
    # several evaluations of one network: the baseline run's first, then one trained on rugged_obstacle
    evs = [Evaluation(tmp_path / f"{i}.json", {"variant": "pose_image", "scenario": "test_c_pit", **d})
           for i, d in enumerate([{"train_scenario": "flat_obstacle", "run_name": "curriculum"},
                                  {"train_scenario": "rugged_obstacle", "run_name": "other"},
                                  {"train_scenario": "rugged_obstacle", "run_name": "baseline_pose_image"}])]
    assert [e.path.stem for e in sorted(evs, key=_vii_rank)] == ["2", "1", "0"]
    # Table V (modal separation) takes the curriculum's stage before a baseline run of the same
    # network, whatever the file order
    v_evs = [Evaluation(tmp_path / f"{name}.json", {"variant": "pose_image", "scenario": "flat_obstacle",
                                                    "protocol": "fixed_seed", "run_name": name, "seed": 0,
                                                    "metrics": {"success_rate": rate, "episodes": 100}})
             for name, rate in (("baseline_difenet", 0.0), ("curriculum", 0.9))]
    table = section_v([], v_evs)
    row = next(ln for ln in table.splitlines() if "| Pose+Image |" in ln and "flat_obstacle" in ln)
    assert "90% / 95%" in row and "curriculum.json" in row, row


def test_variant_names_have_one_definition():
    from terranav_jax import evaluate
    from terranav_jax.nets import VARIANTS, get_variant
    from terranav_jax.report import runs

    assert runs.variant_of is evaluate.variant_of
    for name in VARIANTS:
        assert evaluate.variant_name(get_variant(name)) == name


def test_generalisation_section_reads_heldout_and_test_scenes(tmp_path):
    from terranav_jax.report.generalisation import section_generalisation
    from terranav_jax.report.runs import Evaluation
    from terranav_jax.report.tables import TEST_SCENES, heldout_scenes

    held = heldout_scenes()
    assert len(held) >= 5 and all(h not in TEST_SCENES for h in held)

    def ev(scene, successes, stage="stage5_mixed", protocol="fixed_seed", run="mixed"):
        n = 10
        flags = {k: [False] * n for k in ("overturn", "collision", "timeout", "out_of_bounds", "blowup")}
        flags["timeout"] = [i >= successes for i in range(n)]
        rec = {"success": [i < successes for i in range(n)], **flags, "episode_return": [0.0] * n,
               "episode_length": [10.0] * n, "travelled": [5.0] * n}
        from terranav_jax import metrics as M

        return Evaluation(tmp_path / f"{stage}-{scene}.json", {
            "variant": "pose_image_point", "stage": stage, "run_name": run, "scenario": scene, "protocol": protocol,
            "seed": 0,
            "records": rec, "metrics": M.episode_metrics(rec)})

    evs = [ev(s, 9) for s in TEST_SCENES] + [ev(h, 8 if i else 6) for i, h in enumerate(held)]
    evs += [ev(held[0], 1, protocol="random"), ev("test_c_pit", 2, stage="stage4_full")]  # ignored / no held-out
    md = section_generalisation(evs)
    rows = [ln for ln in md.splitlines() if ln.startswith("| Pose+Image+Point")]
    first = rows[0].split(" | ")
    assert "`mixed/stage5_mixed`" in first[0] and first[1] == "0.90 (5 scenes)"
    assert first[2] == "0.60 **below bar**" and first[3] == "0.80 **below bar**"
    assert first[2 + len(held)] == f"{(6 + 8 * (len(held) - 1)) / (10 * len(held)):.2f}"
    assert not any("stage4_full" in r for r in rows)  # no held-out evaluation: no row
    assert len(rows) == 1 + len(held)  # the pooled row, then one per held-out scene
    assert section_generalisation([]).startswith("_No evaluation")
