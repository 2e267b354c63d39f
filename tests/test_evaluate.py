"""`python -m terranav_jax.evaluate`: jitted vmapped one-episode-per-env evaluation.

Every rollout here shares ONE compiled shape: 4 envs, a 20-step cap, the `straight`
policy and the default env config (scenarios are traced arguments, so flat_open and the
custom YAML reuse the compile).
"""

import collections
import json
from pathlib import Path

import chex
import jax
import numpy as np
import pytest
import yaml

from terranav_jax import evaluate as E
from terranav_jax import metrics as M
from terranav_jax import policies as P

N, STEPS = 4, 20
CAP = {"max_steps": STEPS}


@pytest.fixture(scope="module")
def straight():
    return E.baseline_policy("straight")


@pytest.fixture(scope="module")
def flat(straight):
    return E.evaluate("flat_open", straight, N, seed=0, protocol="fixed_seed", overrides=CAP)


@pytest.fixture(scope="module")
def near_goal_yaml(tmp_path_factory):
    """A scenario the project does not ship: flat, goal 2-3 m straight ahead."""
    path = tmp_path_factory.mktemp("scen") / "near_goal.yaml"
    path.write_text(yaml.safe_dump({
        "description": "custom test scene: a goal just ahead",
        "roughness": {"amplitude": 0.0},
        "start_goal": {"distance": [2.0, 3.0], "heading_noise_deg": 0.0},
        "max_steps": STEPS,
    }))
    return path


def test_one_episode_per_env_and_metrics(flat):
    r = flat.records
    assert r["finished"].all()
    outcomes = sum(r[k].astype(int) for k in M.OUTCOMES)
    np.testing.assert_array_equal(outcomes, np.ones(N, int))  # exactly one way each episode ended
    assert (r["episode_length"] >= 1).all() and (r["episode_length"] <= STEPS).all()
    assert (r["travelled"] > 0.5).all()  # the straight policy drives
    assert flat.metrics == M.episode_metrics(r, control_dt=0.1)
    for k in M.METRIC_KEYS:
        assert k in flat.metrics
    assert flat.meta["protocol"] == "fixed_seed" and flat.meta["seed"] == 0 and flat.meta["episodes"] == N
    chex.assert_shape(flat.qpos, (N, STEPS + 1, flat.qpos.shape[-1]))
    chex.assert_shape(flat.worlds["hf_z"], (N, 128, 128))


def test_deterministic_per_seed(straight, flat):
    again = E.evaluate("flat_open", straight, N, seed=0, protocol="fixed_seed", overrides=CAP)
    chex.assert_trees_all_equal(again.records, flat.records)
    np.testing.assert_array_equal(again.qpos, flat.qpos)
    other = E.evaluate("flat_open", straight, N, seed=1, protocol="fixed_seed", overrides=CAP)
    assert not np.allclose(other.records["start_distance"], flat.records["start_distance"])
    rand = E.evaluate("flat_open", straight, N, seed=0, protocol="random", overrides=CAP)
    assert not np.allclose(rand.records["start_distance"], flat.records["start_distance"])


def test_custom_scenario_yaml_evaluates_and_done_envs_freeze(straight, near_goal_yaml):
    res = E.evaluate(str(near_goal_yaml), straight, N, seed=0, protocol="fixed_seed")
    r = res.records
    assert res.meta["scenario"] == "near_goal" and res.meta["scenario_file"] == str(near_goal_yaml.resolve())
    assert r["finished"].all()
    assert (r["start_distance"] >= 2.0 - 1e-3).all() and (r["start_distance"] <= 3.0 + 1e-3).all()
    assert res.metrics["success_rate"] > 0.5, r
    for i in range(N):  # a finished env is frozen: its pose never changes after its last step
        n = int(r["episode_length"][i])
        if n < STEPS:
            np.testing.assert_array_equal(res.qpos[i, n:], np.broadcast_to(res.qpos[i, n], res.qpos[i, n:].shape))
    succ = r["success"]
    assert (r["final_distance"][succ] < 1.0).all()


def test_centreline_protocol_puts_episode_i_on_lane_i(straight):
    res = E.evaluate("rugged_open", straight, N, seed=0, protocol="centreline", overrides=CAP)
    np.testing.assert_array_equal(res.records["lane"], np.arange(N))
    start, goal = res.worlds["start"], res.worlds["goal"]
    assert np.unique(start[:, 1].round(3)).size == N  # N different lanes
    np.testing.assert_allclose(start[:, 0], start[0, 0])  # all on one line across the field
    np.testing.assert_allclose(goal[:, 1], start[:, 1], atol=1e-5)  # goal straight ahead
    np.testing.assert_allclose(start[:, 2], 0.0, atol=1e-5)  # facing it
    for k in ("hf_z", "obstacle_pos", "obstacle_size", "features"):  # on one terrain
        np.testing.assert_array_equal(res.worlds[k], np.broadcast_to(res.worlds[k][0], res.worlds[k].shape))
    assert res.meta["protocol"] == "centreline" and res.meta["overrides"] == CAP


def test_cli_writes_json_and_npz(tmp_path, capsys, flat):
    out = tmp_path / "ev.json"
    rc = E.main(["--policy", "straight", "--scenario", "flat_open", "--episodes", str(N), "--seed", "0",
                 "--protocol", "fixed_seed", "--set", f"max_steps={STEPS}", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "success_rate" in text and "avg_speed_mps" in text
    data = json.loads(out.read_text())
    assert data["metrics"] == pytest.approx(flat.metrics)
    assert set(M.METRIC_KEYS) <= set(data["metrics"])
    assert len(data["records"]["success"]) == N and len(data["trajectories"]["xy"]) == N
    with np.load(tmp_path / "ev.npz") as z:
        assert z["qpos"].shape[0] == N and z["hf_z"].shape == (N, 128, 128)


def test_cli_renders_an_episode_to_a_gif(tmp_path, capsys, flat):
    """--video: one frame a control step of the chosen episode, by MuJoCo's renderer (the same
    compiled rollout as `flat`); the vehicle moves, so the frames differ."""
    import imageio.v3 as iio

    out = tmp_path / "ep.gif"
    rc = E.main(["--policy", "straight", "--scenario", "flat_open", "--episodes", str(N), "--seed", "0",
                 "--protocol", "fixed_seed", "--set", f"max_steps={STEPS}", "--trajectories", "0",
                 "--video", str(out), "--video-episode", "1"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    frames = iio.imread(out, index=None)
    length = int(flat.records["episode_length"][1])
    chex.assert_shape(frames, (length + 1, 240, 320, frames.shape[-1]))
    assert frames[..., :3].std() > 10 and np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1


def test_errors_come_before_any_compile(tmp_path, capsys, straight):
    with pytest.raises(E.EvalError, match="no_such_scene.*not found"):
        E.make_eval_env("no_such_scene", straight)
    with pytest.raises(E.EvalError, match="does not exist"):
        E.checkpoint_policy(tmp_path / "missing_run")
    (tmp_path / "empty").mkdir()
    with pytest.raises(E.EvalError, match="neither a run folder"):
        E.checkpoint_policy(tmp_path / "empty")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump({"stages": [{"name": "s1", "task": {"scenario": "flat_open"}}]}))
    with pytest.raises(E.EvalError, match="no stage .* has a checkpoint"):
        E.checkpoint_policy(run)
    with pytest.raises(E.EvalError, match="unknown protocol"):
        E.make_eval_env("flat_open", straight, protocol="sideways")
    assert E.main(["--checkpoint", str(tmp_path / "missing_run"), "--scenario", "flat_open"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert E.main(["--policy", "straight", "--scenario", "nowhere.yaml"]) == 2
    assert "not found" in capsys.readouterr().err
    assert E.main(["--scenario", "flat_open"]) == 2  # neither a checkpoint nor a policy
    assert E.main(["--policy", "straight", "--scenario", "flat_open", "--video", str(tmp_path / "a.avi")]) == 2
    assert ".gif or an .mp4" in capsys.readouterr().err
    assert E.main(["--policy", "straight", "--scenario", "flat_open", "--episodes", "2", "--video",
                   str(tmp_path / "a.gif"), "--video-episode", "2"]) == 2
    assert "--video-episode" in capsys.readouterr().err


def test_greedy_policy_from_a_trainer_checkpoint(tmp_path):
    """A stage folder in the trainer's format loads as the greedy policy of its network."""
    from terranav_jax.nets import dummy_observation, get_preset, init_params
    from terranav_jax.train.checkpoint import StageCheckpointer

    run = tmp_path / "run"
    (run / "s1").mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"net_preset": "cpu", "stages": [
        {"name": "s1", "task": {"scenario": "flat_open", "modalities": ["pose"], "reward": "R1", "r_goal": 500.0}},
        {"name": "s2", "task": {"scenario": "flat_obstacle", "modalities": ["pose"], "reward": "R2"}}]}))
    cfg = get_preset("cpu", modalities=("pose",))
    params = init_params(cfg, jax.random.PRNGKey(0))
    ck = StageCheckpointer(run / "s1")
    ck.save(7, collections.namedtuple("S", "params")(params), {"iteration": 7})
    ck.close()
    for where in (run, run / "s1"):
        pol = E.checkpoint_policy(where)
        assert pol.name == "greedy" and pol.variant == "pose" and pol.stage == "s1"
        assert pol.env_config.auto_reset is False
        assert pol.env_config.reward.terms == ("dis", "target") and pol.env_config.reward.r_goal == 500.0
        obs = dummy_observation(cfg, (3,))
        import jax.numpy as jnp

        q = jax.jit(pol.apply)(pol.params, obs, jax.random.PRNGKey(0), jnp.zeros((cfg.num_actions, 2)))
        chex.assert_shape(q, (3, cfg.num_actions))
    with pytest.raises(E.EvalError, match="not a stage"):
        E.checkpoint_policy(run, stage="s9")
    # s2 has no checkpoint: the run folder's default passes over it, and says so (evaluate's note)
    assert E.later_stages_without_checkpoint(run, "s1") == ["s2"]
    assert E.later_stages_without_checkpoint(run / "s1", "s1") == []
    # exported as a model folder: the same policy, without the training state
    from terranav_jax.train.export import ExportError, export_model, main as export_main

    model = export_model(run, tmp_path / "model")
    assert sorted(p.name for p in model.iterdir()) == ["config.yaml", "s1"]
    pol = E.checkpoint_policy(model)
    assert pol.stage == "s1" and pol.variant == "pose"
    chex.assert_trees_all_equal(pol.params, jax.tree.map(np.asarray, params))
    with pytest.raises(ExportError, match="exists"):
        export_model(run, model)
    assert export_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "m2")]) == 2
    assert not (tmp_path / "m2").exists()


@pytest.mark.parametrize("name", ["curriculum-cpu", "nonseparated-s2-cpu"])
def test_the_shipped_models_load_as_the_full_network(name):
    """models/curriculum-cpu (train.export of a `make train` run's stage 4) and
    models/nonseparated-s2-cpu (Table IV's non-separated row, seed 2): the full cpu-preset
    network, its parameters in the shapes that network declares, about a megabyte each."""
    from terranav_jax.nets import NetConfig, param_shapes

    model = Path(__file__).resolve().parents[1] / "models" / name
    pol = E.checkpoint_policy(model)
    assert pol.stage == "stage4_full" and pol.variant == "pose_image_point"
    chex.assert_trees_all_equal_shapes(pol.params, param_shapes(NetConfig(**pol.net)))
    size = sum(f.stat().st_size for f in model.rglob("*") if f.is_file())
    assert size < 3e6, size


def test_straight_policy_steers_at_the_goal():
    import jax.numpy as jnp

    from terranav_jax.actions import lattice_actions

    acts = jnp.asarray(lattice_actions())
    pose = jnp.zeros((3, 4, 4)).at[:, -1, 1].set(jnp.array([0.0, 0.4, -2.0]))  # bearing: ahead, left, far right
    w = acts[jnp.argmax(P._straight_q(None, {"pose": pose}, None, acts), -1), 1]
    np.testing.assert_allclose(np.asarray(w), [0.0, 0.6, -1.0], atol=0.051)
