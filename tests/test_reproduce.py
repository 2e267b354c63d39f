"""`python -m terranav_jax.report.reproduce`: a plan of rows over seeds, trained, evaluated and
pooled into results.json; resumable (finished runs and evaluations are not redone), budgets
and plans checked before anything trains.

One tiny plan for the file: the suite's tiny training config (tests/tiny.py: one compiled
chunk) as two rows, the second loading the first's pose module, over two seeds, evaluated on a
12-step scene. Its four runs differ only in seeds and load sources, so they share one trainer
(train/learners.py keeps it) and its chunk is traced and compiled once.
"""

import json
import shutil

import chex
import numpy as np
import pytest
import yaml
from tiny import tiny_data

from terranav_jax import metrics as M
from terranav_jax.report import plan as P
from terranav_jax.report import reproduce as R
from terranav_jax.train import checkpoint as ckpt
from terranav_jax.train.config import to_dict
from terranav_jax.train.rundir import read_config
from terranav_jax.train.validate import validate

EPISODES = 2


def _write_plan(tmp, rows, **top) -> str:
    data = {"out": str(tmp / "runs"), "report": str(tmp / "report"), "archive": str(tmp / "archive"), "seeds": [0, 1],
            "episodes_per_scene": EPISODES, "scenes": [str(tmp / "short.yaml")], "rows": rows, **top}
    path = tmp / "plan.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


@pytest.fixture(scope="module")
def tiny_plan(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce")
    (tmp / "tiny.yaml").write_text(yaml.safe_dump(tiny_data(tmp / "unused")))
    (tmp / "short.yaml").write_text(yaml.safe_dump({"description": "a short flat scene", "max_steps": 12,
                                                    "roughness": {"amplitude": 0.0}}))
    rows = [
        {"name": "first", "config": str(tmp / "tiny.yaml"),
         "results": [{"table": "VII", "algorithm": "pose_image_point"}, {"table": "VI", "algorithm": "pose_image"},
                     {"table": "IV", "algorithm": "separated", "reference": "first"},
                     # Table V's protocol (random starts) on the short scene, at the suite's episodes
                     {"table": "V", "algorithm": "pose_flat_open", "stage": "a", "scenes": [str(tmp / "short.yaml")],
                      "episodes": EPISODES}]},
        {"name": "second", "config": str(tmp / "tiny.yaml"), "overrides": ["load={pose: '{first}/a'}"],
         "results": [{"table": "VII", "algorithm": "pose_image", "reference": "first/a", "note": "pose from first"},
                     {"table": "VI", "algorithm": "resnet18", "reference": "first/a"},
                     {"table": "IV", "algorithm": "non_separated", "reference": "first"}]},
    ]
    return tmp, rows, _write_plan(tmp, rows)


@pytest.fixture(scope="module")
def reproduced(tiny_plan):
    tmp, rows, path = tiny_plan
    plan = P.load_plan(path)
    out = R.reproduce(plan, log=lambda *_: None)
    return plan, out, json.loads(out["json"].read_text())


def test_every_row_and_seed_trains_evaluates_and_pools(reproduced):
    plan, out, results = reproduced
    for seed in (0, 1):
        for row in ("first", "second"):
            assert P.run_state(plan, plan.row(row), seed) == "done"
    by_alg = {(e["table"], e["algorithm"]): e for e in results["rows"]}
    assert set(by_alg) == {("VII", "pose_image_point"), ("VI", "pose_image"), ("IV", "separated"),
                           ("V", "pose_flat_open"), ("VII", "pose_image"), ("VI", "resnet18"), ("IV", "non_separated")}
    table_v = by_alg["V", "pose_flat_open"]  # its own protocol, in its file name and its entry
    assert table_v["protocol"] == "random" and table_v["episodes_per_scene"] == EPISODES and table_v["seeds"] == [0, 1]
    assert "convergence_episode" not in table_v
    v_json = P.evaluation_path(plan, plan.row("first"), plan.row("first").results[3], "a", 0, table_v["scenes"][0])
    assert v_json.name.endswith(f"-n{EPISODES}-e0-random.json") and json.loads(v_json.read_text())["protocol"] == "random"
    second = by_alg["VII", "pose_image"]
    assert second["seeds"] == [0, 1] and second["complete"] and second["learned"]
    assert second["env_steps"] == 4 * 12 == second["reference_env_steps"]  # num_envs x iterations
    assert second["episodes_per_scene"] == EPISODES and second["protocol"] == "fixed_seed"
    tiny_dt = read_config(plan.run_dir("second", 0)).stages[-1].task.control_dt
    assert all(e["control_dt"] == pytest.approx(tiny_dt) for e in results["rows"])  # each row's period
    for e in results["rows"]:
        for k in M.METRIC_KEYS:
            per_seed = e[k]["per_seed"]
            assert len(per_seed) == 2
            have = [v for v in per_seed if v is not None]
            if have:
                assert e[k]["mean"] == pytest.approx(np.mean(have))
                assert e[k]["std"] == pytest.approx(np.std(have, ddof=1) if len(have) > 1 else 0.0)
    # a seed's metrics pool its evaluations' episodes
    ev = P.evaluation_path(plan, plan.row("second"), plan.row("second").results[0], "a", 1,
                           plan.row("second").results[0].scenes[0])
    assert json.loads(ev.read_text())["metrics"]["episodes"] == EPISODES
    assert second["success_rate"]["per_seed"][1] == json.loads(ev.read_text())["metrics"]["success_rate"]
    for e in (by_alg["VI", "resnet18"], by_alg["IV", "non_separated"]):  # training-curve entries too
        assert len(e["convergence_episode"]["per_seed"]) == 2 and e["train_wall_s"]["mean"] > 0
    md = out["markdown"].read_text()
    assert "Table VII" in md and "Table VI" in md and "Table IV" in md and "`second`: 2/2 seeds" in md
    assert second["note"] == "pose from first"  # how it differs, and its period, in its table
    assert f"(reference first/a: 48); acts every {tiny_dt:g} s; pose from first |" in md
    assert by_alg["VI", "resnet18"]["note"] == "" and "pose from first" not in md.split("## Table VI:")[1]
    assert "## Table V:" in md and f"{EPISODES} episodes, `random`" in md and " / 1.00 |" in md  # paper: 100 %
    assert "/ 3.409" in md and "/ 1364" in md  # the paper's numbers beside ours (Tables IV and VI)
    for fig in out["figures"].values():  # Figs. 6-8 from the same runs (empty tables: a placeholder)
        assert fig.exists() and fig.stat().st_size > 1000 and f"results_figures/{fig.name}" in md


def test_a_plan_lets_its_compiled_programs_go_between_rows_when_memory_maps_run_short(reproduced, monkeypatch):
    """A plan compiles more programs than one process can map (vm.max_map_count): after each
    row it releases the kept ones once past half the limit (train/programs.py), and a plan
    continued after a release gives the same tables."""
    from terranav_jax.train import programs

    plan, _, results = reproduced
    released = []
    monkeypatch.setattr(programs, "map_limit", lambda: 2)  # any process is past half of it
    monkeypatch.setattr(programs, "release", lambda: released.append(True))
    logs = []
    again = R.reproduce(plan, log=logs.append)
    assert len(released) == 4 and sum("released the kept compiled programs" in line for line in logs) == 4  # 2 rows x 2 seeds
    assert json.loads(again["json"].read_text()) == results


def test_a_table_without_rows_in_the_plan_gets_no_figure(reproduced, tmp_path):
    from terranav_jax.report.results import write_figures

    plan, out, results = reproduced
    for old in out["figures"].values():  # an earlier build's figures, Fig. 7 among them
        shutil.copy(old, tmp_path / old.name)
    without_vi = [e for e in results["rows"] if e["table"] != "VI"]
    figures = write_figures(plan, without_vi, tmp_path)
    assert set(figures) == {"IV", "VII"} and sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f.name for f in figures.values())


def test_a_second_call_redoes_nothing(reproduced, monkeypatch):
    plan, out, results = reproduced
    evals = sorted((plan.out / "evaluations").glob("*.json"))
    stamps = [p.stat().st_mtime_ns for p in evals]
    monkeypatch.setattr(R, "train_row", lambda *a, **k: pytest.fail("a finished run was trained again"))
    again = R.reproduce(plan, log=lambda *_: None)
    assert [p.stat().st_mtime_ns for p in sorted((plan.out / "evaluations").glob("*.json"))] == stamps
    assert json.loads(again["json"].read_text()) == results
    # a call narrowed to one row (--rows first) tabulates every row of the plan all the same
    alone = R.reproduce(P.load_plan(plan.path, rows=["first"]), log=lambda *_: None)
    assert json.loads(alone["json"].read_text()) == results


def test_a_fresh_checkout_has_every_finished_row_from_the_archive(reproduced, monkeypatch):
    plan, out, results = reproduced
    # archived small: logs and results, no training state; parameters where another row loads them
    first, second = plan.archived_dir("first", 0), plan.archived_dir("second", 0)
    assert (first / "config.yaml").exists() and (first / "a" / "episodes.csv").exists()
    assert (first / "a" / "done.json").exists() and (second / "a" / "done.json").exists()
    steps = ckpt.complete_steps(first / "a" / "checkpoints")  # `second` loads {first}/a: its parameters
    assert len(steps) == 1 and ckpt.read_meta(first / "a", steps[0])["exported"]  # alone (no replay, no optimiser)
    assert not (second / "a" / "checkpoints").exists()
    assert not [p for p in plan.archive.rglob("*") if p.is_dir() and p.name == "tb"]  # TensorBoard's events
    chex.assert_trees_all_equal(ckpt.load_params(first / "a"), ckpt.load_params(plan.live_dir("first", 0) / "a"))
    saved = to_dict(read_config(plan.live_dir("second", 0)))  # made with the training folder's path
    aside = plan.out.with_name("runs-aside")
    shutil.move(plan.out, aside)  # a fresh checkout: no training folders, no evaluations under out
    try:
        assert plan.run_dir("first", 0) == first and P.run_state(plan, plan.row("second"), 1) == "done"
        cfg = P.row_config(plan, plan.row("second"), 0)  # its sources are filled in from the archive
        assert cfg.stages[0].transfer.load["pose"] == str(first / "a")
        validate(cfg, check_sources=True)  # the archived stage is a load source like any other
        assert R._comparable(plan, saved) == R._comparable(plan, to_dict(cfg))  # the same run either way
        from terranav_jax import evaluate as E

        monkeypatch.setattr(R, "train_row", lambda *a, **k: pytest.fail("an archived run was trained again"))
        monkeypatch.setattr(E, "evaluate", lambda *a, **k: pytest.fail("an archived evaluation was run again"))
        again = R.reproduce(plan, log=lambda *_: None)
        assert json.loads(again["json"].read_text()) == results  # the same tables, curves and budgets
        assert not plan.out.exists() or not any(plan.out.rglob("*.json"))
    finally:
        shutil.rmtree(plan.out, ignore_errors=True)
        shutil.move(aside, plan.out)


@pytest.mark.parametrize("plan_file", ["reproduce.yaml", "reproduce_mixed.yaml"])
def test_the_plans_archive_is_kept_by_git(plan_file):
    """The plan's archive lies under docs/ and no ignore rule of the repository hides it (a `runs/`
    rule would: the archive's folder is named runs)."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    plan = P.load_plan(root / "configs" / plan_file, seeds=[0])
    probe = (root / plan.archive if not plan.archive.is_absolute() else plan.archive) / "curriculum-s0" / "config.yaml"
    try:
        out = subprocess.run(["git", "-C", str(root), "check-ignore", "--no-index", "-q", str(probe)], capture_output=True)
    except FileNotFoundError:
        pytest.skip("no git here")
    if out.returncode == 128:
        pytest.skip("not a git checkout")
    assert out.returncode == 1, f"{probe} is ignored by git"


@pytest.mark.parametrize("plan_file, archived", [("reproduce.yaml", 33), ("reproduce_mixed.yaml", 14)])
def test_every_archived_run_was_trained_with_its_rows_config(plan_file, archived):
    """Each run in a plan's archive has its row's config at its seed, as `reproduce` compares them
    before training on (and as results.json's budgets are read from the configs). A change to a
    config a plan names (configs/archived/) would make the archive another protocol's."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    plan = P.load_plan(root / "configs" / plan_file)
    checked = 0
    for row in plan.rows:
        for seed in plan.seeds if row.learned else []:
            saved = plan.archived_dir(row.name, seed) / "config.yaml"
            if not saved.exists():
                continue
            ours = R._comparable(plan, to_dict(P.row_config(plan, row, seed)))
            assert R._comparable(plan, to_dict(read_config(saved.parent))) == ours, f"{row.name} seed {seed}"
            checked += 1
    assert checked >= archived  # the runs the repository's archive holds


def test_the_archives_scenarios_are_the_files_it_was_trained_and_evaluated_on():
    """Run folders name their scenarios; configs/archived/scenarios.yaml holds the sha256 of each
    shipped scenario file as the archive used it. An edited scenario fails here by name."""
    import hashlib

    from terranav_jax.env.scenario import SCENARIO_DIR, shipped_scenarios

    frozen = yaml.safe_load((SCENARIO_DIR.parents[0] / "archived" / "scenarios.yaml").read_text())
    assert {"rugged_obstacle", "train_mixed", "test_e_novel_pits", "heldout_pit_field"} <= set(frozen)
    assert set(frozen) <= set(shipped_scenarios()), "a frozen scenario file was removed"
    for name, digest in frozen.items():
        got = hashlib.sha256((SCENARIO_DIR / f"{name}.yaml").read_bytes()).hexdigest()
        assert got == digest, f"configs/scenarios/{name}.yaml changed since the archive used it"


def test_the_mixture_plan_differs_from_the_plan_only_in_stage_4s_scenes():
    """configs/reproduce_mixed.yaml: its curriculum and non-separated rows are configs/reproduce.yaml's
    rows of those names (learner, budget, selection, restarts, sensors, what they load) with stage 4
    trained on train_mixed instead of rugged_obstacle, and nothing else; its tables are VII and IV.
    (Its other Table VII rows act at the archive's 0.1 s like its curriculum, unlike the plan's
    0.3 s Table VII: the next test holds each to its own curriculum's stage 4.)"""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    main, mixed = (P.load_plan(root / "configs" / f, seeds=[0]) for f in ("reproduce.yaml", "reproduce_mixed.yaml"))
    assert {r.table for row in mixed.rows for r in row.results} == {"VII", "IV"}
    for name in ("curriculum", "nonseparated"):
        configs = []
        for plan in (main, mixed):
            cfg = to_dict(P.row_config(plan, plan.row(name), 0))
            text = json.dumps(R._comparable(plan, cfg)).replace(str(plan.out), "<out>")
            configs.append(json.loads(text))
        ours, theirs = configs
        four = [i for i, st in enumerate(theirs["stages"]) if st["task"]["scenario"] == "train_mixed"]
        assert four == [len(theirs["stages"]) - 1], name  # the last stage only: stage 4 or the one stage
        assert ours["stages"][four[0]]["task"]["scenario"] == "rugged_obstacle"
        theirs["stages"][four[0]]["task"]["scenario"] = "rugged_obstacle"
        assert theirs == ours, name
    assert all(st["task"]["scenario"] == "train_mixed" for row in mixed.rows if row.learned
               for st in to_dict(P.row_config(mixed, row, 0))["stages"][-1:]), "every stage 4 on train_mixed"


@pytest.mark.parametrize("plan_file, curriculum, control_dt", [("reproduce.yaml", "curriculum_dt03", 0.3),
                                                                ("reproduce_mixed.yaml", "curriculum", 0.1)])
def test_table_vii_trains_every_row_as_its_curriculums_stage_4(plan_file, curriculum, control_dt):
    """Table VII's learned rows: every stage of every row acts every `control_dt` seconds (the
    straight policy too), and each other perception's stage 4 is its curriculum's stage 4 (learner,
    collection, replay schedule, selection, restarts, scene, reward, termination rule) with only its
    sensors, what it loads and freezes, the LSTM and (RGB's raw frames) the replay's size changed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    plan = P.load_plan(root / "configs" / plan_file, seeds=[0])
    rows = [row for row in plan.rows if any(r.table == "VII" for r in row.results)]
    assert {r.algorithm for row in rows for r in row.results if r.table == "VII"} == set(P.TABLES["VII"])
    for row in rows:
        for r in row.results:
            assert P.result_control_dt(plan, row, r) == pytest.approx(control_dt), row.name
    configs = {row.name: to_dict(P.row_config(plan, row, 0)) for row in rows if row.learned}
    assert all(st["task"]["control_dt"] == pytest.approx(control_dt) for cfg in configs.values() for st in cfg["stages"])
    four = configs.pop(curriculum)["stages"][-1]
    assert four["name"] == "stage4_full"

    def comparable(stage):
        stage = json.loads(json.dumps(stage))
        stage["task"].pop("modalities")
        stage.pop("transfer")
        stage["replay"].pop("buffer_size")
        stage["sensors"] = stage["sensors"]["preset"]  # each sensor's settings are the preset's
        return stage

    assert set(configs) == {"pose_image", "pose_point", "laser_only", "rgb_only"}
    for name, cfg in configs.items():
        (stage,) = cfg["stages"]
        assert comparable(stage) == comparable(four), name
        assert cfg["net"].get("use_lstm", True) == (name in ("pose_image", "pose_point")), name
        assert all(src.startswith(str(plan.run_dir(curriculum, 0))) for src in stage["transfer"]["load"].values()), name


def test_a_policy_row_acts_at_its_own_control_period(tmp_path):
    """`control_dt` on a policy row: its policy's env acts at that period, its evaluations' file
    names say so (a row at another period never reads them), and its results carry it."""
    from terranav_jax import evaluate as E

    path = _write_plan(tmp_path, [{"name": "straight", "policy": "straight", "control_dt": 0.3,
                                   "results": [{"table": "VII", "algorithm": "straight"}]},
                                  {"name": "slow", "policy": "straight", "results": [{"table": "VII", "algorithm": "straight"}]}],
                       scenes=["test_a_boulders"])
    plan = P.load_plan(path)
    fast, slow = plan.row("straight"), plan.row("slow")
    assert fast.control_dt == 0.3 and slow.control_dt is None
    assert P.evaluation_name(plan, fast, fast.results[0], "straight", 0, "test_a_boulders") == \
        f"straight-dt0.3-test_a_boulders-n{EPISODES}-e0.json"
    assert P.evaluation_name(plan, slow, slow.results[0], "straight", 0, "test_a_boulders") == \
        f"slow-test_a_boulders-n{EPISODES}-e0.json"
    assert P.result_control_dt(plan, fast, fast.results[0]) == 0.3
    assert P.result_control_dt(plan, slow, slow.results[0]) == pytest.approx(0.1)  # EnvConfig's default
    assert E.baseline_policy("straight", "R", 0.3).env_config.control_dt == 0.3
    assert E.baseline_policy("straight", "R").env_config.control_dt == pytest.approx(0.1)


def test_a_run_folder_of_another_config_is_refused(reproduced, tiny_plan):
    plan, _, _ = reproduced
    tmp, rows, _ = tiny_plan
    changed = [rows[0], {**rows[1], "overrides": rows[1]["overrides"] + ["lr=0.5"]}]
    other = P.load_plan(_write_plan(tmp, changed))
    # the finished run is "done" by its stages; asked to train it again, the config is compared
    with pytest.raises(P.PlanError, match="second-s0: made with another config"):
        R.train_row(other, other.row("second"), 0, log=lambda *_: None)


def test_plan_errors_are_one_line_naming_the_key(tiny_plan, tmp_path, capsys):
    tmp, rows, _ = tiny_plan
    cases = [
        ([{**rows[0], "colour": 1}], "rows[0].colour: unknown key"),
        ([{**rows[0], "results": [{"table": "VII", "algorithm": "sonar"}]}], "rows[0].results[0].algorithm"),
        ([rows[1]], "rows[0].overrides: {first} must name an earlier row"),
        ([rows[0], {**rows[1], "name": "first"}], "rows[1].name: 'first' is already a row"),
        ([{**rows[0], "config": "nope.yaml"}], "rows[0].config: no such file"),
        # a budget below the reference's: half the iterations of the row it is compared with
        ([rows[0], {**rows[1], "overrides": rows[1]["overrides"] + ["iterations=6"]}],
         "rows.second.results[0]: 24 env steps, below its reference first/a's 48"),
        ([{**rows[0], "results": [{"table": "V", "algorithm": "pose_flat_open", "protocol": "lanes"}]}],
         "rows[0].results[0].protocol: one of ['random', 'fixed_seed', 'centreline'], got 'lanes'"),
        ([{**rows[0], "results": [{"table": "V", "algorithm": "pose_flat_open", "episodes": 0}]}],
         "rows[0].results[0].episodes: a positive integer, got 0"),
        ([{**rows[0], "control_dt": 0.3}], "rows[0].control_dt: only for a policy row"),
        ([{"name": "s", "policy": "straight", "control_dt": 0.25, "results": [{"table": "VII", "algorithm": "straight"}]}],
         "rows[0].control_dt: seconds in [0.02, 1], a multiple of the physics timestep 0.02, got 0.25"),
    ]
    scenes = [str(tmp / "short.yaml")]
    for plan_rows, message in cases:
        path = _write_plan(tmp_path, plan_rows, scenes=scenes)
        with pytest.raises(P.PlanError, match=message.replace("[", r"\[").replace("]", r"\]")):
            P.load_plan(path)
        assert R.main(["--plan", path, "--dry-run"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("reproduce: error:") and "\n" not in err and message in err
    with pytest.raises(P.PlanError, match="--rows: 'third'"):
        P.load_plan(_write_plan(tmp_path, rows, scenes=scenes), rows=["third"])
    narrowed = P.load_plan(_write_plan(tmp_path, rows, scenes=scenes), rows=["first"], seeds=[3])
    assert [r.name for r in narrowed.rows] == ["first"] and [r.name for r in narrowed.every_row] == ["first", "second"]
    narrowed = P.load_plan(_write_plan(tmp_path, rows, scenes=scenes), rows=["second"], seeds=[3])
    assert [r.name for r in narrowed.rows] == ["first", "second"] and narrowed.seeds == (3,)  # with what it loads
    assert narrowed.planned_seeds == (0, 1, 3)  # results.json counts a row complete against the plan's seeds


def test_table_v_results_default_to_the_papers_setup(tmp_path):
    """A Table V result without scenes, protocol or episodes takes its paper row's; --episodes
    sets every evaluation's episodes, Table V's too."""
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_data(tmp_path / "unused")))
    rows = [{"name": "c", "config": str(cfg), "results": [
        {"table": "V", "algorithm": "pose_flat_open", "stage": "a"},
        {"table": "V", "algorithm": "pose_image_flat_obstacle", "stage": "a"},
        {"table": "V", "algorithm": "pose_point_rugged_open", "stage": "a"},
        {"table": "VII", "algorithm": "pose_image_point"}]}]
    path = _write_plan(tmp_path, rows, scenes=["test_a_boulders"])
    plan = P.load_plan(path)
    v = plan.row("c").results
    assert [(r.scenes, r.protocol, plan.episodes(r)) for r in v] == [
        (("flat_open",), "random", 100), (("flat_obstacle",), "fixed_seed", 100),
        (("rugged_open",), "centreline", 10), (("test_a_boulders",), "fixed_seed", EPISODES)]
    names = [P.evaluation_name(plan, plan.row("c"), r, "a", 0, r.scenes[0]) for r in v]
    assert names == ["c-s0-a-flat_open-n100-e0-random.json", "c-s0-a-flat_obstacle-n100-e0.json",
                     "c-s0-a-rugged_open-n10-e0-centreline.json", f"c-s0-a-test_a_boulders-n{EPISODES}-e0.json"]
    quick = P.load_plan(path, episodes=3)
    assert [quick.episodes(r) for r in quick.row("c").results] == [3, 3, 3, 3]


def test_a_cell_says_how_many_seeds_it_stands_for():
    from terranav_jax.report.results import _ms, spread

    assert _ms(spread([0.5, 0.7, 0.9]), 2) == "0.70 ± 0.20"
    assert _ms(spread([0.437, None, None]), 3, "not converged") == "0.437 (1 of 3 seeds; 2 not converged)"
    assert _ms(spread([0.4, None, 0.6]), 1, "not converged") == "0.5 ± 0.1 (2 of 3 seeds; 1 not converged)"
    assert _ms(spread([None, None]), 1, "not converged") == "not converged"
    assert _ms(spread([1.0, None]), 1) == "1.0 (1 of 2 seeds; 1 without a value)"
