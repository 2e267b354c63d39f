"""The dueling-DQN trainer: jit without retracing, learning on a fixed batch, frozen modules,
checkpoints and exact resume, greedy evaluation, and config errors.

Compiles are the cost here (MJX): every test shares ONE trainer (4 envs, a tiny network),
so the suite compiles one `init`, one `chunk` and one evaluation.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from types import SimpleNamespace

import chex
import jax
import jax.numpy as jnp
import numpy as np
import yaml
import optax
import pytest

from terranav_jax.train import checkpoint as ckpt_lib
from terranav_jax.train.config import CONFIG_DIR, ConfigError, build_config, load_config
from terranav_jax.train.resolve import net_config, resolve_sensors
from terranav_jax.train.dqn import make_train
from terranav_jax.metrics import episode_metrics
from terranav_jax.train.evaluate import OUTCOMES, evaluate_policy
from terranav_jax.compilation_cache import enable_compilation_cache
from terranav_jax.frame_features import FeatureQ
from terranav_jax.train.keys import stage_key
from terranav_jax.train.run import StopFlag, initial_params, run_stage

from tiny import CHUNK, tiny_config

STAGE1 = CONFIG_DIR / "stage1_pose.yaml"  # pose only: needs no sensors


@pytest.fixture(scope="module")
def tiny(tiny_trainer):
    return tiny_trainer


def leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_chunks_run_under_jit_without_retracing(tiny):
    cfg, trainer = tiny
    state = trainer.init_state(jax.random.PRNGKey(0))
    metrics = []
    for _ in range(3):  # chex.assert_max_traces(n=1) on the chunk raises on a second trace
        state, m = trainer.chunk(state)
        metrics.append(jax.device_get(m))
    assert trainer.chunk._cache_size() == 1
    assert int(state.iteration) == 3 * CHUNK and int(state.buffer.total) == 3 * CHUNK
    chex.assert_shape(metrics[0]["episode_done"], (CHUNK, 4))
    chex.assert_shape(metrics[0]["loss"], (CHUNK,))
    loss = np.concatenate([m["loss"] for m in metrics])
    assert np.isnan(loss[0]) and np.isfinite(loss[-CHUNK:]).all()  # learning starts after 2 rows
    assert int(state.grad_steps) == int(np.isfinite(loss).sum())
    done = np.concatenate([m["episode_done"] for m in metrics])
    assert done.sum() >= 4  # max_steps 12: every env finished an episode
    eps = np.concatenate([m["epsilon"] for m in metrics])
    np.testing.assert_allclose(eps[0], 0.6, rtol=1e-6)
    assert np.all(np.diff(eps) < 0)  # eps decays per env step (Table III, read as max(eps_min, ...))


def test_loss_falls_on_a_fixed_batch(tiny):
    _, trainer = tiny
    rng = np.random.default_rng(0)
    b = 64
    obs = {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)) * [5.0, 1.0, 0.5, 0.5], jnp.float32)}
    nobs = {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)) * [5.0, 1.0, 0.5, 0.5], jnp.float32)}
    batch = {"obs": obs, "next_obs": nobs,
             "action": jnp.asarray(rng.integers(0, trainer.env.num_actions, b), jnp.int32),
             "reward": jnp.asarray(rng.normal(size=b) * 3.0, jnp.float32),
             "done": jnp.asarray(rng.random(b) < 0.2)}
    params = trainer.net.init(jax.random.PRNGKey(1), obs)["params"]
    opt_state = trainer.tx.init(params)
    target = params
    losses = []
    p, steps = params, jnp.zeros((), jnp.int32)
    for _ in range(150):
        # target held fixed: this is a regression on fixed targets, so the loss must fall
        p, _, opt_state, steps, loss, _ = trainer.update(p, target, opt_state, {}, jnp.zeros((), jnp.int32), batch)
        losses.append(float(loss))
    assert losses[-1] < 0.3 * losses[0], losses[::25]


def test_n_step_target_discounts_by_gamma_to_the_n(tiny, tmp_path):
    """y = R_n + gamma^n (1 - done) Q_target(s_{t+n}, argmax Q_online): the loss matches it."""
    cfg, trainer = tiny
    stage = tiny_config(tmp_path, n_step=3, gamma=0.9, double_dqn=True).stages[0]
    from terranav_jax.train.dqn import make_train

    three = make_train(stage, trainer.net_cfg, env=trainer.env)  # the loss only: no env compile
    rng = np.random.default_rng(3)
    b = 8
    obs = {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)), jnp.float32)}
    # as the replay builds them: frames lag 9, 6, 3 of s_{t+3} are frames lag 6, 3, 0 of s_t
    nobs = {"pose": jnp.concatenate([obs["pose"][:, 1:], jnp.asarray(rng.normal(size=(b, 1, 4)), jnp.float32)], 1)}
    batch = {"obs": obs, "next_obs": nobs, "action": jnp.asarray(rng.integers(0, 21, b), jnp.int32),
             "reward": jnp.asarray(rng.normal(size=b), jnp.float32), "done": jnp.asarray([True, False] * 4)}
    params = trainer.net.init(jax.random.PRNGKey(1), obs)["params"]
    target = trainer.net.init(jax.random.PRNGKey(2), obs)["params"]
    q = lambda p, o: trainer.net.apply({"params": p}, o)  # noqa: E731
    a_star = jnp.argmax(q(params, nobs), -1)
    q_next = jnp.take_along_axis(q(target, nobs), a_star[:, None], -1)[:, 0]
    y = batch["reward"] + 0.9 ** 3 * (1.0 - batch["done"]) * q_next
    q_sa = jnp.take_along_axis(q(params, obs), batch["action"][:, None], -1)[:, 0]
    expected = jnp.mean(optax.huber_loss(q_sa, y, delta=1.0))
    loss, _ = three.loss_fn(params, target, {}, batch)
    np.testing.assert_allclose(float(loss), float(expected), rtol=1e-5)
    one, _ = trainer.loss_fn(params, target, {}, batch)  # n = 1 discounts by gamma only
    assert abs(float(one) - float(loss)) > 1e-4


@pytest.fixture(scope="module")
def frozen_pose(tiny, tmp_path_factory):
    """(config, trainer of its stage b): stage b loads stage a's pose module and freezes it, and
    learns from mirrored transitions half the time (so the suite compiles no other trainer for it)."""
    _, trainer = tiny
    cfg = tiny_config(tmp_path_factory.mktemp("frozen"),
                      stages=[{"name": "a"}, {"name": "b", "load": {"pose": "a"}, "freeze": ["pose"], "mirror": 0.5}])
    stage = cfg.stages[1]
    return cfg, make_train(stage, net_config(cfg, stage), env=trainer.env)


def test_frozen_modules_unchanged_after_a_stage(tiny, frozen_pose, tmp_path):
    _, trainer = tiny
    cfg, trainer_b = frozen_pose
    assert trainer_b.frozen == ("pose",) and trainer_b.cached == ("pose",)
    run_dir = tmp_path / "run"
    for i, tr in enumerate((trainer, trainer_b)):
        result = run_stage(run_dir, cfg, i, StopFlag(), progress=False, trainer=tr)
        assert not result.get("interrupted")
    a = ckpt_lib.load_params(run_dir / "a")
    b = ckpt_lib.load_params(run_dir / "b")
    assert leaves_equal(a["pose"], b["pose"]), "the frozen, loaded pose module changed"
    k_params = jax.random.split(stage_key(cfg, 1))[1]  # how run_stage draws stage b's fresh parameters
    b0 = jax.device_get(initial_params(run_dir, cfg, cfg.stages[1], trainer.net_cfg, k_params))
    assert leaves_equal(b0["pose"], a["pose"])  # loaded from stage a ...
    assert not leaves_equal(b0["policy"], b["policy"])  # ... while the policy did train in stage b
    for name in ("episodes.csv", "iterations.csv", "done.json"):
        assert (run_dir / "b" / name).exists()
    with (run_dir / "b" / "iterations.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2 * CHUNK


def test_frozen_modules_are_outside_the_optimiser(frozen_pose):
    """Freezing is static: the optimiser state, the target network and the gradient cover the
    trainable modules only, and the replay keeps the frozen encoder's features, not raw frames."""
    _, trainer_b = frozen_pose
    state = trainer_b.init_state(jax.random.PRNGKey(0))
    assert set(state.params) == {"policy"} and set(state.target_params) == {"policy"}
    assert set(state.frozen) == {"pose"}
    opt_leaves = jax.tree.leaves(state.opt_state)
    assert sum(x.size for x in opt_leaves) < 3 * sum(x.size for x in jax.tree.leaves(state.params)) + 10
    chex.assert_shape(state.buffer.frames["pose"], (None, 4, trainer_b.net_cfg.pose_hidden[-1]))
    chex.assert_shape(state.features["pose"], (4, 10, trainer_b.net_cfg.pose_hidden[-1]))


def test_feature_path_q_values_equal_the_raw_path(frozen_pose):
    """The actor's Q from the frozen encoder's feature history equals Q of the raw observation
    (every env, after episodes have ended and restarted), and the loss on stored features equals
    the loss on the raw frames they came from."""
    _, trainer_b = frozen_pose
    net = trainer_b.net
    state = trainer_b.init_state(jax.random.PRNGKey(4))
    for _ in range(3):  # 18 iterations of 12-step episodes: every env has reset at least once
        state, _ = trainer_b.chunk(state)
        feats, _, _ = trainer_b.observe(state)
        q_feat = net.apply({"params": state.full_params()}, feats, method=type(net).head)
        q_raw = net.apply({"params": state.full_params()}, {"pose": state.env.env.obs["pose"]})
        chex.assert_trees_all_close(q_feat, q_raw, atol=1e-5, rtol=1e-5)
    # the learner: a raw batch and the same batch as frozen-encoder features give one loss
    rng = np.random.default_rng(0)
    b = 16
    raw = {k: {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)), jnp.float32)} for k in ("obs", "next_obs")}
    batch = {**raw, "action": jnp.asarray(rng.integers(0, 21, b), jnp.int32),
             "reward": jnp.asarray(rng.normal(size=b), jnp.float32), "done": jnp.asarray(rng.random(b) < 0.3)}
    full = jax.device_get(state.full_params())
    encode = lambda x: net.apply({"params": full}, "pose", x, method=type(net).encode)  # noqa: E731
    feat_batch = {**batch, "obs": {"pose": encode(raw["obs"]["pose"])}, "next_obs": {"pose": encode(raw["next_obs"]["pose"])}}
    target = {**full, "policy": jax.tree.map(lambda x: x * 0.9, full["policy"])}  # frozen pose: shared
    loss_raw, _ = make_train(dataclasses.replace(trainer_b.stage, transfer=dataclasses.replace(trainer_b.stage.transfer, freeze=())),
                             trainer_b.net_cfg, env=trainer_b.env).loss_fn(full, target, {}, batch)
    loss_feat, _ = trainer_b.loss_fn({"policy": full["policy"]}, {"policy": target["policy"]},
                                     {"pose": full["pose"]}, feat_batch)
    np.testing.assert_allclose(float(loss_feat), float(loss_raw), rtol=1e-5)


def test_mirrored_transitions_learn_from_the_mirrored_frames_features(frozen_pose):
    """learner.mirror: the actor also encodes each newest frame's mirror image with the frozen
    encoder and the replay keeps those features; a batch mirrored from them gives the loss the
    raw learner gives on the mirrored raw frames."""
    from terranav_jax.mirror import MIRROR_SUFFIX, mirror_module_input, mirror_permutation, mirror_transitions

    _, trainer_b = frozen_pose
    net = trainer_b.net
    state = trainer_b.init_state(jax.random.PRNGKey(5))
    state, m = trainer_b.chunk(state)
    assert np.isfinite(np.asarray(m["loss"])).any()  # it learnt, from mirrored batches among others
    full = jax.device_get(state.full_params())
    encode = lambda x: net.apply({"params": full}, "pose", x, method=type(net).encode)  # noqa: E731
    _, row, _ = trainer_b.observe(state)
    newest = state.env.env.obs["pose"][:, -1]
    chex.assert_trees_all_close(row["pose" + MIRROR_SUFFIX], encode(mirror_module_input("pose", newest)),
                                atol=1e-6, rtol=1e-6)
    assert "pose" + MIRROR_SUFFIX in state.buffer.stacked  # rebuilt over the frame lags like the others
    # the learner: features and their stored mirror twins give the loss of the mirrored raw frames
    rng = np.random.default_rng(1)
    b = 16
    raw = {k: {"pose": jnp.asarray(rng.normal(size=(b, 4, 4)), jnp.float32)} for k in ("obs", "next_obs")}
    batch = {**raw, "action": jnp.asarray(rng.integers(0, trainer_b.env.num_actions, b), jnp.int32),
             "reward": jnp.asarray(rng.normal(size=b), jnp.float32), "done": jnp.asarray(rng.random(b) < 0.3)}
    feats = {k: {"pose": encode(raw[k]["pose"]), "pose" + MIRROR_SUFFIX: encode(mirror_module_input("pose", raw[k]["pose"]))}
             for k in ("obs", "next_obs")}
    perm, key = mirror_permutation(trainer_b.env.actions), jax.random.PRNGKey(3)
    target = {**full, "policy": jax.tree.map(lambda x: x * 0.9, full["policy"])}
    raw_learner = make_train(dataclasses.replace(trainer_b.stage, transfer=dataclasses.replace(trainer_b.stage.transfer, freeze=())),
                             trainer_b.net_cfg, env=trainer_b.env)
    loss_raw, _ = raw_learner.loss_fn(full, target, {}, mirror_transitions(batch, key, 0.5, perm))
    loss_feat, _ = trainer_b.loss_fn({"policy": full["policy"]}, {"policy": target["policy"]}, {"pose": full["pose"]},
                                     mirror_transitions({**batch, **feats}, key, 0.5, perm))
    np.testing.assert_allclose(float(loss_feat), float(loss_raw), rtol=1e-5)


def test_checkpoint_round_trip(tiny, tmp_path):
    _, trainer = tiny
    state = trainer.init_state(jax.random.PRNGKey(3))
    state, _ = trainer.chunk(state)
    saver = ckpt_lib.StageCheckpointer(tmp_path / "s")
    saver.save(CHUNK, state, {"iteration": CHUNK, "note": "x"})
    restored, meta = saver.restore(state)
    assert meta["iteration"] == CHUNK and meta["note"] == "x"
    assert leaves_equal(jax.device_get(state), restored)
    params = ckpt_lib.load_params(tmp_path / "s")
    assert leaves_equal(jax.device_get(state.full_params()), params)


def test_resume_equals_uninterrupted(tiny, tmp_path):
    _, trainer = tiny
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK)
    full, parts = tmp_path / "full", tmp_path / "parts"
    run_stage(full, cfg, 0, StopFlag(), progress=False, trainer=trainer)
    stop = StopFlag()
    stop.requested = True  # as if Ctrl-C came during the first chunk: save after it and return
    first = run_stage(parts, cfg, 0, stop, progress=False, trainer=trainer)
    assert first["interrupted"] and first["iteration"] == CHUNK
    assert not (parts / "a" / "done.json").exists()
    run_stage(parts, cfg, 0, StopFlag(), progress=False, trainer=trainer)  # resumes from the checkpoint

    like = jax.device_get(trainer.init_state(jax.random.PRNGKey(0)))
    s_full, _ = ckpt_lib.StageCheckpointer(full / "a").restore(like)
    s_parts, _ = ckpt_lib.StageCheckpointer(parts / "a").restore(like)
    assert int(s_full.iteration) == 3 * CHUNK
    assert leaves_equal(s_full, s_parts), "resumed run differs from the uninterrupted one"
    for name in ("episodes.csv", "iterations.csv"):
        rows = []
        for d in (full, parts):
            with (d / "a" / name).open() as f:
                rows.append([{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)])
        assert rows[0] == rows[1], name


def test_greedy_evaluation_records(tiny):
    _, trainer = tiny
    params = trainer.net.init(jax.random.PRNGKey(0), {"pose": jnp.zeros((1, 4, 4))})["params"]
    recs = evaluate_policy(trainer.env, trainer.net, params, jax.random.PRNGKey(5), 3)
    again = evaluate_policy(trainer.env, trainer.net, params, jax.random.PRNGKey(5), 3)
    for k in OUTCOMES + ("episode_return", "episode_length", "travelled", "speed_mean", "start_distance"):
        assert recs[k].shape == (3,), k
        np.testing.assert_array_equal(recs[k], again[k])  # deterministic per key
    assert recs["finished"].all() and (recs["episode_length"] <= 12).all()
    ends = sum(recs[k].astype(int) for k in ("success", "collision", "overturn", "timeout", "out_of_bounds", "blowup"))
    np.testing.assert_array_equal(ends, 1)  # exactly one cause per episode
    s = episode_metrics(recs)  # the one summary (the evaluate CLI's JSON keys)
    assert s["episodes"] == 3 and 0.0 <= s["success_rate"] <= 1.0
    # `first`: episodes 1 and 2 alone are episodes 1 and 2 of the whole (a screen inside a validation)
    head = evaluate_policy(trainer.env, trainer.net, params, jax.random.PRNGKey(5), 1, capacity=3)
    rest = evaluate_policy(trainer.env, trainer.net, params, jax.random.PRNGKey(5), 2, capacity=3, first=1)
    assert len(np.unique(recs["start_distance"])) == 3  # three different episodes
    for k in recs:
        np.testing.assert_array_equal(np.concatenate([head[k], rest[k]]), recs[k], err_msg=k)
    np.testing.assert_allclose(s["avg_travelled_m"], recs["travelled"].mean(), rtol=1e-6)
    np.testing.assert_allclose(s["strike_rate"], recs["strike"].mean())


def stuck_steps(distances, window, progress):
    """The rollout's stuck rule replayed on one episode's distances to the goal (start first):
    steps since the distance last fell `progress` below its reference, after each step."""
    ref, since, out = distances[0], 0, []
    for d in distances[1:]:
        if d < ref - progress:
            ref, since = d, 0
        else:
            since += 1
        out.append(since)
    return np.array(out)


class MemoryOnly(FeatureQ):
    """FeatureQ whose stateless (raw frame stack) call fails: a rollout built with it traces only
    if it steps the memory path (each frame encoded once)."""

    def __call__(self, *args, **kwargs):
        raise AssertionError("the rollout called the raw frame stacks")


@pytest.fixture(scope="module")
def rollouts(tiny):
    """`run(fn, n, stop=False, need=0, sparams=None) -> (records, qpos, worlds, loop_steps)` over the
    two compiled queue rollouts `one_each` (7 slots for 7 episodes; Q of the raw frame stacks) and
    `queue` (3 slots; Q from per-frame features, FeatureQ's memory path, as the Evaluator runs it),
    so every comparison of the two also compares the two Q paths."""
    from terranav_jax.rollout import make_rollout

    _, trainer = tiny
    params = trainer.net.init(jax.random.PRNGKey(0), {"pose": jnp.zeros((1, 4, 4))})["params"]
    q = lambda p, obs, k, a: trainer.net.apply({"params": p}, obs)  # noqa: E731
    W, P = 4, 0.35  # 12-step episodes at <= 0.1 m a step: some get stuck, some do not
    fns = {"one_each": make_rollout(trainer.env, q, capacity=7, slots=7, keep=7, stuck_window=W, stuck_progress=P),
           "queue": make_rollout(trainer.env, MemoryOnly(trainer.net), capacity=7, slots=3, resets_per_step=1,
                                 stuck_window=W, stuck_progress=P)}
    key, lanes = jax.random.PRNGKey(8), jnp.full((7,), -1, jnp.int32)

    def run(fn, n, stop=False, need=0, sparams=None):
        keys = jax.random.split(key, n)
        keys = jnp.concatenate([keys, jnp.zeros((7 - n,) + keys.shape[1:], keys.dtype)])
        rec, qpos, worlds, steps = fns[fn](params, keys, lanes, jnp.int32(n), sparams or trainer.env.params,
                                           jax.random.PRNGKey(0), jnp.asarray(stop), jnp.int32(need))
        return {k: np.asarray(v[:n]) for k, v in rec.items()}, np.asarray(qpos), worlds, int(steps)

    return trainer, run, W, P


def test_a_decided_evaluation_stops_and_keeps_its_finished_episodes(rollouts):
    """need (traced: the same program): the queue stops once fewer than `need` of the n episodes
    can still succeed; the episodes that finished by then are exactly those of the whole run."""
    trainer, run, _, _ = rollouts
    near = trainer.env.params.replace(distance=jnp.asarray([1.2, 2.4], jnp.float32))  # some reach it in 12 steps
    whole, _, _, steps = run("queue", 7, sparams=near)
    wins = int(whole["success"].sum())
    assert whole["finished"].all() and 0 < wins < 7, whole["success"]
    reachable, _, _, steps_reachable = run("queue", 7, need=wins, sparams=near)  # never decided before the end
    for k in whole:
        np.testing.assert_array_equal(reachable[k], whole[k], err_msg=k)
    assert steps_reachable == steps
    for need in (wins + 1, 7):  # decided at the (8 - need)-th failure; 7: at the first
        lost, _, _, steps_lost = run("queue", 7, need=need, sparams=near)
        done = lost["finished"]
        for k in whole:
            np.testing.assert_array_equal(lost[k][done], whole[k][done], err_msg=k)
        assert int((done & ~lost["success"]).sum()) >= 8 - need  # fewer than `need` successes were left possible
        assert steps_lost <= steps
    assert not done.all() and steps_lost < steps  # the first failure came before the last episodes ended


def test_an_episodes_world_does_not_depend_on_the_episodes_that_start_with_it(rollouts):
    """On rough ground (roughness and slopes drawn: the same two compiled programs, other scenario
    params) the queue (3 slots, one start per step) and one env per episode (7 start together)
    give the same records bit for bit: episodes start one reset at a time, since a vmapped reset
    rounds a terrain by its batch size and rough ground turns last bits into other episodes."""
    trainer, run, _, _ = rollouts
    p = trainer.env.params
    rough = p.replace(rough_amp=jnp.asarray(0.1, jnp.float32),
                      mounds=p.mounds.at[0, :6].set(jnp.asarray([2.0, 3.0, 2.0, 3.0, 0.3, 0.5])))
    one_each, _, worlds, _ = run("one_each", 7, sparams=rough)
    queue, _, _, _ = run("queue", 7, sparams=rough)
    z = np.asarray(worlds.hf.z)
    assert z.std(axis=(1, 2)).min() > 1e-3, "the ground is not rough: the test would show nothing"
    for k in one_each:
        np.testing.assert_array_equal(queue[k], one_each[k], err_msg=k)


def test_queue_evaluation_equals_one_env_per_episode(rollouts):
    """The rollout's queue (3 slots for 7 episodes, one new episode per step: slots wait) gives
    exactly the per-episode records of one env per episode (7 slots, the evaluator before the
    queue); a 3-episode evaluation served by the same compiled program (capacity 7, traced n)
    gives the first 3 of `split(key, 3)`'s episodes; the loop stops when the last episode ends.
    The stuck record replays from the kept trajectories, and stop_stuck (traced: the same
    program) ends exactly those episodes at the step they became stuck. Two compiled programs
    in all (compiles dominate this test)."""
    trainer, run, W, P = rollouts

    alone, qpos, worlds, _ = run("one_each", 7)
    queued, _, _, steps = run("queue", 7)
    assert alone["finished"].all() and set(alone) == set(queued)
    assert (alone["episode_length"] > 10).any()  # longer than the frame history: FeatureQ's wraps
    for k in alone:
        np.testing.assert_array_equal(queued[k], alone[k], err_msg=k)
    assert alone["success"].any() or alone["timeout"].any()
    lengths = alone["episode_length"].astype(int)  # 7 episodes over 3 slots: no slot idles until the slowest ends
    assert lengths.sum() / 3 <= steps <= lengths.sum()
    few, _, _, _ = run("queue", 3)
    three, _, _, _ = run("one_each", 3)
    for k in three:
        np.testing.assert_array_equal(few[k], three[k], err_msg=k)
    # stuck: replayed from the trajectories (chassis xy to the goal)
    goal = np.asarray(worlds.goal)
    since = [stuck_steps(np.linalg.norm(qpos[i, : lengths[i] + 1, :2] - goal[i, :2], axis=-1), W, P) for i in range(7)]
    np.testing.assert_array_equal(alone["stuck"], [s[-1] >= W for s in since])
    assert 0 < alone["stuck"].sum() < 7, alone["stuck"]  # the rule decides something here
    stopped, _, _, _ = run("one_each", 7, stop=True)
    first_stuck = [int(np.argmax(s >= W)) + 1 if (s >= W).any() else None for s in since]
    for i in range(7):
        if first_stuck[i] is None:  # never stuck: the same episode
            assert stopped["episode_length"][i] == lengths[i] and stopped["success"][i] == alone["success"][i]
        else:
            assert stopped["episode_length"][i] == min(first_stuck[i], lengths[i]) and stopped["stuck"][i]
            ended_by_env = first_stuck[i] == lengths[i]
            assert stopped["timeout"][i] == (alone["timeout"][i] and ended_by_env)


def test_feature_q_steps_equal_the_raw_frame_stacks(tiny):
    """FeatureQ's memory path (each frame encoded once, the stack read from a feature history)
    gives the raw 4-frame stack's Q at every step of episodes of 3 envs that start at different
    steps (a fresh episode repeats its first frame, by the env's history rule)."""
    from terranav_jax.env.ugv_env import FRAME_LAGS, HISTORY

    _, trainer = tiny
    fq = FeatureQ(trainer.net)
    params = trainer.net.init(jax.random.PRNGKey(1), {"pose": jnp.zeros((1, 4, 4))})["params"]
    frames = np.random.default_rng(0).normal(size=(25, 3, 4)).astype(np.float32)
    starts = {0: [0, 0, 0], 7: [1], 12: [0, 2], 21: [2]}  # step at which each env's episode (re)starts
    step = np.zeros(3, np.int32)
    history = np.zeros((3, HISTORY, 4), np.float32)
    memory = fq.init_memory(3)
    run = jax.jit(fq.step)
    for t in range(25):
        for e in starts.get(t, []):
            step[e] = 0
        for e in range(3):  # the env's own history rule (UGVEnv._reset / _transition)
            history[e] = frames[t, e] if step[e] == 0 else history[e]
            history[e, step[e] % HISTORY] = frames[t, e]
        obs = {"pose": jnp.asarray(history[np.arange(3)[:, None], (step[:, None] - np.asarray(FRAME_LAGS)) % HISTORY])}
        q_mem, memory = run(params, obs, jnp.asarray(step), memory)
        chex.assert_trees_all_close(q_mem, fq(params, obs), atol=1e-5, rtol=1e-5)
        step += 1
    assert fq == FeatureQ(trainer.net) and hash(fq) == hash(FeatureQ(trainer.net))


def test_select_best_keeps_the_best_validation_parameters(tiny, tmp_path):
    """select_best: validation evals during training, the best one's parameters become the
    stage's final checkpoint, and the final (test) evaluation runs on other episodes."""
    from terranav_jax.train.keys import validation_key
    from terranav_jax.train.selection import BestParams

    _, trainer = tiny
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK, eval_every=CHUNK, eval_episodes=3, select_best=True)
    result = run_stage(tmp_path / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    stage_dir = tmp_path / "run" / "a"
    with (stage_dir / "evals.csv").open() as f:
        rows = list(csv.DictReader(f))
    val = [r for r in rows if r["split"] == "val"]
    assert [int(r["iteration"]) for r in val] == [CHUNK, 2 * CHUNK, 3 * CHUNK]  # the last: after the loop
    assert [r["split"] for r in rows].count("test") == 1
    score = lambda r: (float(r["success_rate"]), float(r["avg_episode_reward"]))  # noqa: E731
    top = max(score(r) for r in val)
    first_top = next(int(r["iteration"]) for r in val if score(r) == top)
    assert result["selected"]["iteration"] == first_top == BestParams(stage_dir).info["iteration"]
    # the stage's result holds the selected parameters, and they score the best on validation
    final = ckpt_lib.load_params(stage_dir)
    assert leaves_equal(final, BestParams(stage_dir).restore(final))
    again = episode_metrics(evaluate_policy(trainer.env, trainer.net, final, validation_key(cfg, 0), 3))
    np.testing.assert_allclose((again["success_rate"], again["avg_episode_reward"]), top, rtol=1e-5)


def test_should_validate_follows_the_screen():
    from types import SimpleNamespace

    from terranav_jax.train.selection import should_validate

    from terranav_jax.train.selection import fewest_successes

    stage = SimpleNamespace(selection=SimpleNamespace(screen_margin=0.15, screen_floor=0.0, screen_episodes=20,
                                                      eval_episodes=100, stop_decided=True))
    best = SimpleNamespace(info={"success_rate": 0.8})
    screen = lambda rate, n=20: {"success_rate": rate, "episodes": n}  # noqa: E731
    assert should_validate(stage, best, None)  # no screening: always
    assert should_validate(stage, SimpleNamespace(info=None), screen(0.0))  # nothing kept yet
    assert should_validate(stage, None, screen(0.0))
    assert should_validate(stage, best, screen(0.65))  # at best - margin
    assert not should_validate(stage, best, screen(0.6))
    assert not should_validate(stage, best, screen(1.0, 5))  # stopped early: decided, it could not pass
    # stop_decided: the fewest successes that can still pass a screen (13 / 20 = 0.65) or keep a
    # validation (80 / 100: a tie on success is decided by the mean return); 0 = never stop
    assert fewest_successes(stage, best, "screen") == 13 and fewest_successes(stage, best, "val") == 80
    assert fewest_successes(stage, None, "val") == 0 == fewest_successes(stage, SimpleNamespace(info=None), "val")
    off = SimpleNamespace(selection=SimpleNamespace(**{**vars(stage.selection), "stop_decided": False}))
    assert fewest_successes(off, best, "val") == 0
    # screen_floor: no validation under it, with or without a best so far; the higher of the two
    # thresholds decides a screen, and a screen stops early against the floor alone too
    floored = SimpleNamespace(selection=SimpleNamespace(**{**vars(stage.selection), "screen_floor": 0.4}))
    assert not should_validate(floored, None, screen(0.35)) and should_validate(floored, None, screen(0.4))
    assert not should_validate(floored, SimpleNamespace(info=None), screen(0.35))
    assert should_validate(floored, best, screen(0.65)) and not should_validate(floored, best, screen(0.6))
    low = SimpleNamespace(info={"success_rate": 0.3})  # best - margin = 0.15: the floor decides
    assert not should_validate(floored, low, screen(0.35)) and should_validate(stage, low, screen(0.35))
    assert fewest_successes(floored, None, "screen") == 8 == fewest_successes(floored, low, "screen")
    assert fewest_successes(floored, best, "screen") == 13 and fewest_successes(floored, None, "val") == 0


def test_screening_decides_the_validations(tiny, tmp_path):
    """screen_episodes: a screen on its own episodes before every validation during training and
    before the last parameters'; the validation runs only when the screen is within
    screen_margin of the best so far. With nothing kept by the end (every screen under
    screen_floor), the last parameters are validated whole, so the stage has a result."""
    from terranav_jax.train.keys import screen_key, validation_key

    _, trainer = tiny
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK, eval_every=CHUNK, eval_episodes=3, select_best=True,
                      screen_episodes=2, screen_margin=0.0)
    run_stage(tmp_path / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    with (tmp_path / "run" / "a" / "evals.csv").open() as f:
        rows = list(csv.DictReader(f))
    screens = [r for r in rows if r["split"] == "screen"]
    assert [int(r["iteration"]) for r in screens] == [CHUNK, 2 * CHUNK, 3 * CHUNK]  # the last parameters too
    best = None
    for it in (CHUNK, 2 * CHUNK, 3 * CHUNK):
        scr = next(float(r["success_rate"]) for r in screens if int(r["iteration"]) == it)
        val = [float(r["success_rate"]) for r in rows if r["split"] == "val" and int(r["iteration"]) == it]
        assert len(val) == int(best is None or scr >= best)  # margin 0
        if val:
            best = val[0] if best is None else max(best, val[0])
    # the screen's episodes are their own: a screen repeats on its key, not the validation's
    assert not np.array_equal(np.asarray(screen_key(cfg, 0)), np.asarray(validation_key(cfg, 0)))
    # nothing succeeds in the tiny scene: under a floor no screen passes, and the last parameters
    # are validated whole (no screen at the end), so they are the stage's result
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK, eval_every=CHUNK, eval_episodes=3, select_best=True,
                      screen_episodes=2, screen_floor=0.5)
    result = run_stage(tmp_path / "floor", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    with (tmp_path / "floor" / "a" / "evals.csv").open() as f:
        rows = [(r["split"], int(r["iteration"]), int(r["episodes"])) for r in csv.DictReader(f)]
    assert rows == [("screen", CHUNK, 2), ("screen", 2 * CHUNK, 2), ("val", 3 * CHUNK, 3), ("test", 3 * CHUNK, 3)]
    assert result["selected"]["iteration"] == 3 * CHUNK


# An evaluator that compiles nothing, for the stand-in evaluations below: a background compile
# still running when the process exits aborts it (the real evaluator is not called there).
NO_COMPILE = SimpleNamespace(compile_async=lambda *a: None, compiling=lambda: False, wait=lambda: None)


def stand_in_records(success, finished=None) -> dict:
    """The records a rollout returns for these episode outcomes (the stand-in evaluations below):
    a failure is a timeout, and episodes that did not finish (a decided evaluation) are zero."""
    from terranav_jax.rollout import FLAGS

    finished = np.ones(len(success), bool) if finished is None else finished
    rec = {k: np.zeros(len(success), bool) for k in FLAGS + ("stuck",)}
    rec.update(success=success & finished, timeout=~success & finished, finished=finished)
    for k in ("episode_return", "episode_length", "travelled", "speed_mean", "start_distance", "final_distance"):
        rec[k] = np.where(success, 10.0, 1.0).astype(np.float32) * finished
    return rec


def test_a_screen_inside_the_validation_runs_only_the_rest(tiny, tmp_path, monkeypatch):
    """screen_in_validation: a screen is the validation's first screen_episodes (its key, episodes
    0 ..), a validation after it runs only the other episodes and pools the screen's, so every
    validation row is the whole validation of those parameters. The evaluations are a stand-in
    whose episode i has an outcome set by (parameters, key, i), as the rollout's does."""
    from terranav_jax.train import run as run_lib
    from terranav_jax.train.keys import validation_key

    _, trainer = tiny
    calls = []

    def success_of(params, key, n):  # episode i's outcome: the same whichever call runs it
        seed = abs(hash((float(sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(params))),
                         tuple(np.asarray(key).tolist())))) % 2**32
        return np.random.default_rng(seed).random(n) < 0.6

    def outcomes(env, net, params, key, num, capacity=None, slots=None, need=0, first=0):
        calls.append((tuple(np.asarray(key).tolist()), num, first, need))
        success = success_of(params, key, capacity)[first:first + num]
        return stand_in_records(success)

    monkeypatch.setattr(run_lib, "evaluate_policy", outcomes)
    monkeypatch.setattr(run_lib, "evaluator", lambda *a, **k: NO_COMPILE)  # nothing to compile for a stand-in
    cfg = tiny_config(tmp_path, iterations=4 * CHUNK, eval_every=CHUNK, eval_episodes=8, select_best=True,
                      screen_episodes=3, screen_margin=1.0, screen_in_validation=True, stop_decided=False)
    run_stage(tmp_path / "in", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    val_key = tuple(np.asarray(validation_key(cfg, 0)).tolist())
    during = calls[:-1]  # then the test
    assert [c[1:3] for c in during] == [(3, 0), (5, 3)] * 4  # screen: episodes 0-2; the rest: 3-7 (the last too)
    assert {c[0] for c in during} == {val_key} and calls[-1][0] != val_key and calls[-1][1:3] == (8, 0)
    with (tmp_path / "in" / "a" / "evals.csv").open() as f:
        rows = [r for r in csv.DictReader(f)]
    vals = [r for r in rows if r["split"] == "val"]
    screens = [r for r in rows if r["split"] == "screen"]
    assert len(vals) == 4 and all(int(r["episodes"]) == 8 for r in vals) and len(screens) == 4
    for scr, val in zip(screens, vals):
        # the validation pools the screen's 3 episodes with its other 5: 8 outcomes, the screen's first
        s3, s8 = float(scr["success_rate"]) * 3, float(val["success_rate"]) * 8
        assert round(s3) <= round(s8) <= round(s3) + 5
    # off (the default): the screen has its own key and the validation runs all its episodes
    calls.clear()
    cfg = tiny_config(tmp_path, iterations=2 * CHUNK, eval_every=CHUNK, eval_episodes=8, select_best=True,
                      screen_episodes=3, screen_margin=1.0, stop_decided=False)
    run_stage(tmp_path / "own", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    assert calls[0][0] != val_key and [c[1:3] for c in calls[:2]] == [(3, 0), (8, 0)]


def test_an_evaluation_decided_early_logs_the_bounds_of_its_success_rate():
    """11 failures of a 34-episode screen decide it: its finished episodes read 0 %, the whole
    screen could still have read 0-68 %."""
    from terranav_jax.train.logs import success_bounds

    assert success_bounds({"episodes": 11, "success_rate": 0.0}, 34) == \
        {"planned_episodes": 34, "success_min": 0.0, "success_max": 23 / 34}
    assert success_bounds({"episodes": 40, "success_rate": 0.775}, 100) == \
        {"planned_episodes": 100, "success_min": 0.31, "success_max": 0.91}
    assert success_bounds({"episodes": 8, "success_rate": 0.5}) == \
        {"planned_episodes": 8, "success_min": 0.5, "success_max": 0.5}
    with pytest.raises(ValueError, match="planned_episodes 4 < the 8"):
        success_bounds({"episodes": 8, "success_rate": 0.5}, 4)


def test_decided_evaluations_keep_the_same_parameters(tiny, tmp_path, monkeypatch):
    """stop_decided: screens and validations that stop once decided keep exactly the parameters
    (and the test evaluation) of a stage that runs every episode, with fewer episodes. The
    evaluations here are a stand-in with outcomes set by (parameters, key, episode) that stops
    like the rollout (its own test above): in the tiny scene nothing succeeds."""
    from terranav_jax.train import run as run_lib

    _, trainer = tiny
    ran = []

    def outcomes(env, net, params, key, num, capacity=None, slots=None, need=0, first=0):
        seed = abs(hash((float(sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(params))),
                         tuple(np.asarray(key).tolist())))) % 2**32
        # each evaluation its own success rate, so that some fall below the best and stop early
        # whatever the training's float rounding on this machine (the seed depends on it)
        rng = np.random.default_rng(seed)
        success = rng.random(num) < rng.uniform(0.05, 0.95)
        if not ran:  # the first screen fails whole: under the floor with no best yet
            success[:] = False
        finished = np.ones(num, bool)
        if need:  # the rollout's rule, episodes ending in order
            failures = np.cumsum(~success)
            decided = np.nonzero(num - failures < need)[0]
            if decided.size:
                finished[decided[0] + 1:] = False
        ran.append(int(finished.sum()))
        return stand_in_records(success, finished)

    monkeypatch.setattr(run_lib, "evaluate_policy", outcomes)
    monkeypatch.setattr(run_lib, "evaluator", lambda *a, **k: NO_COMPILE)  # nothing to compile for a stand-in
    out = {}
    for stop in (False, True):
        ran.clear()
        cfg = tiny_config(tmp_path, iterations=6 * CHUNK, eval_every=CHUNK, eval_episodes=8, select_best=True,
                          screen_episodes=4, screen_margin=0.25, screen_floor=0.5, stop_decided=stop)
        result = run_stage(tmp_path / f"stop{stop}", cfg, 0, StopFlag(), progress=False, trainer=trainer)
        with (tmp_path / f"stop{stop}" / "a" / "evals.csv").open() as f:
            rows = [(r["split"], int(r["iteration"]), int(r["episodes"]), float(r["success_rate"]),
                     int(r["planned_episodes"]), float(r["success_min"]), float(r["success_max"]))
                    for r in csv.DictReader(f)]
        out[stop] = (result, ckpt_lib.load_params(tmp_path / f"stop{stop}" / "a"), rows, sum(ran))
    (full, full_params, full_rows, full_n), (cut, cut_params, cut_rows, cut_n) = out[False], out[True]
    # a row's bounds: what its whole evaluation could still read; they hold the whole run's rate
    assert all(r[4] == r[2] and r[5] == r[6] == r[3] for r in full_rows)
    assert all(c[4] == f[2] and c[5] - 1e-9 <= f[3] <= c[6] + 1e-9 for c, f in zip(cut_rows, full_rows))
    assert any(c[5] < c[6] for c in cut_rows)
    full_rows, cut_rows = [r[:4] for r in full_rows], [r[:4] for r in cut_rows]
    # screen_floor: a screen under 0.5 gets no validation, the first one (no best yet) included
    low = {r[1] for r in full_rows if r[0] == "screen" and r[3] < 0.5}
    assert CHUNK in low and not low & {r[1] for r in full_rows if r[0] == "val"}
    assert cut["selected"] == full["selected"] and cut["eval"] == full["eval"]
    assert leaves_equal(cut_params, full_params)
    assert [r[:2] for r in cut_rows] == [r[:2] for r in full_rows]  # the same screens and validations ran
    assert all(r[2] == {"screen": 4, "val": 8, "test": 8}[r[0]] for r in full_rows)
    assert any(r[2] < {"screen": 4, "val": 8, "test": 8}[r[0]] for r in cut_rows) and cut_n < full_n
    assert [r for r in cut_rows if r[0] == "test"] == [r for r in full_rows if r[0] == "test"]  # a test runs whole


def test_restarts_keep_the_best_validation_run(tiny, tmp_path):
    """restarts: K runs with their own keys in <stage>/restart_<r>/, all on the same validation
    and test episodes; the best on validation is copied up as the stage's result. Restart 0
    is the single run. Side by side (the default, two threads) they give what one after the
    other gives."""
    from terranav_jax.train.run import run_restarts

    _, trainer = tiny
    settings = dict(iterations=2 * CHUNK, eval_every=CHUNK, eval_episodes=3, select_best=True)
    cfg = tiny_config(tmp_path, restarts=2, **settings)
    assert cfg.stages[0].selection.concurrent_restarts == 2
    run_dir = tmp_path / "run"
    result = run_restarts(run_dir, cfg, 0, StopFlag(), progress=False, trainer=trainer)
    seq_dir = tmp_path / "one_after_another"
    sequential = run_restarts(seq_dir, tiny_config(tmp_path, restarts=2, concurrent_restarts=1, **settings), 0,
                              StopFlag(), progress=False, trainer=trainer)
    run_stage(tmp_path / "single", tiny_config(tmp_path, **settings), 0, StopFlag(), progress=False, trainer=trainer)
    single = json.loads((tmp_path / "single" / "a" / "done.json").read_text())
    subs = [json.loads((run_dir / "a" / f"restart_{r}" / "done.json").read_text()) for r in range(2)]

    def csv_rows(path):  # without the wall clock
        with path.open() as f:
            return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]

    logs = [csv_rows(run_dir / "a" / f"restart_{r}" / "iterations.csv") for r in range(2)]
    assert logs[0] == csv_rows(tmp_path / "single" / "a" / "iterations.csv")  # restart 0 = the single run
    assert subs[0]["selected"] == single["selected"] and subs[0]["eval"] == single["eval"]
    assert logs[0] != logs[1]  # restart 1 trained with another key
    # the kept restart: the better validation score (success, then return; the first on a tie)
    score = [(s["selected"]["success_rate"], s["selected"]["avg_episode_reward"]) for s in subs]
    best = 0 if score[0] >= score[1] else 1
    assert result["restart"] == best
    assert [r["selected"] for r in result["restarts"]] == [s["selected"] for s in subs]
    assert result["eval"] == subs[best]["eval"]
    # side by side = one after another, but for the clock: the same logs, choices, parameters
    for r in range(2):
        assert csv_rows(seq_dir / "a" / f"restart_{r}" / "iterations.csv") == logs[r]
        assert csv_rows(seq_dir / "a" / f"restart_{r}" / "evals.csv") == \
            csv_rows(run_dir / "a" / f"restart_{r}" / "evals.csv")
        assert leaves_equal(ckpt_lib.load_params(seq_dir / "a" / f"restart_{r}"),
                            ckpt_lib.load_params(run_dir / "a" / f"restart_{r}"))
    clockless = lambda res: {k: v for k, v in res.items() if "wall" not in k and k not in ("restarts", "train_s",  # noqa: E731
                             "eval_s", "env_steps_per_s", "steady_env_steps_per_s", "concurrent_restarts", "started_after_s")}
    assert clockless(sequential) == clockless(result)
    assert [(r["selected"], r["test_success_rate"]) for r in sequential["restarts"]] == \
        [(r["selected"], r["test_success_rate"]) for r in result["restarts"]]
    seq_subs = [json.loads((seq_dir / "a" / f"restart_{r}" / "done.json").read_text()) for r in range(2)]
    np.testing.assert_allclose(sequential["wall_s"], seq_subs[0]["wall_s"] + seq_subs[1]["wall_s"])
    # side by side the stage's wall is the elapsed time: at least the longer restart's, below their sum
    assert max(s["wall_s"] for s in subs) <= result["wall_s"] < subs[0]["wall_s"] + subs[1]["wall_s"]
    assert result["env_steps_all_restarts"] == 2 * result["env_steps"]
    # <stage>/ holds the kept restart's parameters and logs, and its done.json the summary
    assert leaves_equal(ckpt_lib.load_params(run_dir / "a"), ckpt_lib.load_params(run_dir / "a" / f"restart_{best}"))
    assert csv_rows(run_dir / "a" / "evals.csv") == csv_rows(run_dir / "a" / f"restart_{best}" / "evals.csv")
    assert json.loads((run_dir / "a" / "done.json").read_text())["restart"] == best
    # val and test episodes are shared: both restarts' test rows are on the same episodes, so a
    # restart re-evaluated on its own checkpoint repeats its numbers
    from terranav_jax.train.keys import eval_key

    again = episode_metrics(evaluate_policy(trainer.env, trainer.net, ckpt_lib.load_params(run_dir / "a"), eval_key(cfg, 0), 3))
    np.testing.assert_allclose(again["success_rate"], subs[best]["eval"]["success_rate"])
    np.testing.assert_allclose(again["avg_episode_reward"], subs[best]["eval"]["avg_episode_reward"], rtol=1e-5)
    # resume: finished restarts are not rerun; the choice and the copy are made again
    (run_dir / "a" / "done.json").unlink()
    stamps = [(run_dir / "a" / f"restart_{r}" / "iterations.csv").stat().st_mtime_ns for r in range(2)]
    assert json.loads(json.dumps(run_restarts(run_dir, cfg, 0, StopFlag(), progress=False, trainer=trainer))) \
        == json.loads((run_dir / "a" / "done.json").read_text()) == json.loads(json.dumps(result))
    assert stamps == [(run_dir / "a" / f"restart_{r}" / "iterations.csv").stat().st_mtime_ns for r in range(2)]



def test_bar_stop_ends_restarts_together_whatever_their_timing():
    """BarStop: a restart that posts an iteration waits for the others to evaluate it; the
    stage stops at the first iteration any restart reached the bar, and nobody trains past it."""
    import random
    import threading
    import time

    from terranav_jax.train.selection import BarStop

    for trial in range(4):
        board, seen, rng = BarStop([0, 1, 2]), {}, random.Random(trial)

        def restart(r):
            for it in range(1, 9):
                time.sleep(rng.random() * 0.01)  # each thread at its own pace
                seen.setdefault(r, []).append(it)
                if board.post(r, it, reached=(r == 2 and it >= 5) or (r == 1 and it == 6)):
                    break
            board.end(r)

        threads = [threading.Thread(target=restart, args=(r,)) for r in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert seen == {r: [1, 2, 3, 4, 5] for r in range(3)} and (board.stop, board.by) == (5, 2)
    # a stop decided before a crash stands; an ended restart is waited for no more
    board = BarStop([0, 1], known=3, by=1)
    board.end(1)
    assert not board.post(0, 2, reached=False) and board.post(0, 3, reached=False)


def test_stop_at_ends_the_stage_at_the_first_validation_that_reaches_it(tiny, tmp_path, monkeypatch):
    """selection.stop_at: the stage ends at the first validation with at least that success
    rate; side by side restarts end at the same iteration (each trained exactly as without
    stop_at up to there), the one that reached it is kept, its validation is not run again,
    and a stage resumed after the stop was decided (with or without the state saved) ends
    the same. The evaluations are a stand-in: restart 1's third validation succeeds."""
    import shutil
    import threading

    from terranav_jax.train import run as run_lib
    from terranav_jax.train.keys import validation_key
    from terranav_jax.train.run import run_restarts
    from terranav_jax.train.selection import BarStop

    _, trainer = tiny
    calls, target, val_runs = {}, {}, []

    def fingerprint(params):
        return float(sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(params)))

    def outcomes(env, net, params, key, num, capacity=None, slots=None, need=0, first=0):
        fp, who = fingerprint(params), threading.current_thread().name
        if np.array_equal(np.asarray(key), np.asarray(validation_key(cfg, 0))):
            val_runs.append(fp)
            calls[who] = calls.get(who, 0) + 1
            if who == "restart-1" and calls[who] == 3:
                target.setdefault("fp", fp)
        success = np.arange(num) < (num if fp == target.get("fp") else num // 4)
        return stand_in_records(success)

    monkeypatch.setattr(run_lib, "evaluate_policy", outcomes)
    monkeypatch.setattr(run_lib, "evaluator", lambda *a, **k: NO_COMPILE)
    settings = dict(iterations=6 * CHUNK, eval_every=CHUNK, eval_episodes=8, select_best=True, restarts=2,
                    checkpoint_every=CHUNK)
    with pytest.raises(ConfigError, match="stop_at"):
        tiny_config(tmp_path, stop_at=0.75, concurrent_restarts=1, **settings)
    cfg = tiny_config(tmp_path, stop_at=0.75, **settings)
    run_dir = tmp_path / "stop"
    result = run_restarts(run_dir, cfg, 0, StopFlag(), progress=False, trainer=trainer)
    subs = [json.loads((run_dir / "a" / f"restart_{r}" / "done.json").read_text()) for r in range(2)]
    assert [s["iterations"] for s in subs] == [3 * CHUNK] * 2
    assert [s["stopped_at"] for s in subs] == [{"iteration": 3 * CHUNK, "by": 1, "validated": True}] * 2
    assert result["restart"] == 1 and result["selected"] == {"iteration": 3 * CHUNK, "success_rate": 1.0,
                                                             "avg_episode_reward": 10.0}

    def rows(path):
        with path.open() as f:
            return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]

    for r in range(2):  # a validation at every chunk up to the stop, none again after it, then the test
        assert [(e["split"], int(e["iteration"])) for e in rows(run_dir / "a" / f"restart_{r}" / "evals.csv")] == \
            [("val", CHUNK), ("val", 2 * CHUNK), ("val", 3 * CHUNK), ("test", 3 * CHUNK)]
    assert len(val_runs) == 6
    # training up to the stop is that of the stage without stop_at
    plain = tmp_path / "plain"
    run_restarts(plain, tiny_config(tmp_path, **settings), 0, StopFlag(), progress=False, trainer=trainer)
    for r in range(2):
        full = rows(plain / "a" / f"restart_{r}" / "iterations.csv")
        assert rows(run_dir / "a" / f"restart_{r}" / "iterations.csv") == full[:3 * CHUNK]
    # resumed after the stop was decided: with the stop's state saved, nothing trains again; with
    # only the decision on disk (the state saved a chunk before), it trains to the stop and ends there
    expected = {r: subs[r] for r in range(2)}
    assert ckpt_lib.complete_steps(run_dir / "a" / "restart_0" / "checkpoints")[-1] == 3 * CHUNK
    at_stop = ckpt_lib.load_params(run_dir / "a" / "restart_0")
    shutil.rmtree(run_dir / "a" / "restart_0" / "checkpoints" / str(3 * CHUNK))
    for d in [run_dir / "a"] + [run_dir / "a" / f"restart_{r}" for r in range(2)]:
        (d / "done.json").unlink()
    calls.clear()
    val_runs.clear()
    again = run_restarts(run_dir, cfg, 0, StopFlag(), progress=False, trainer=trainer)
    assert len(val_runs) == 1  # restart 0's validation at the stop, after training its last chunk again
    assert leaves_equal(ckpt_lib.load_params(run_dir / "a" / "restart_0"), at_stop)
    clock = ("wall_s", "train_s", "env_steps_per_s", "steady_env_steps_per_s", "eval_s", "started_after_s")
    for r in range(2):
        sub = json.loads((run_dir / "a" / f"restart_{r}" / "done.json").read_text())
        assert {k: v for k, v in sub.items() if k not in clock} == {k: v for k, v in expected[r].items() if k not in clock}
    assert again["restart"] == 1 and again["selected"] == result["selected"]
    # a Ctrl-C as restart 0 finished evaluating the stop's iteration: it saved there before
    # restart 1's validation decided the stop (restart 0 has no decision on disk, and no test).
    # Resumed, it stops where it is (the stage stopped there), never trains past it
    for d in [run_dir / "a"] + [run_dir / "a" / f"restart_{r}" for r in range(2)]:
        (d / "done.json").unlink()
    (run_dir / "a" / "restart_0" / BarStop.FILE).unlink()
    for r in range(2):
        evals = run_dir / "a" / f"restart_{r}" / "evals.csv"
        with evals.open() as f:
            kept = [row for row in csv.DictReader(f) if row["split"] != "test"]
        with evals.open("w", newline="") as f:
            w = csv.DictWriter(f, list(kept[0]))
            w.writeheader()
            w.writerows(kept)
    val_runs.clear()
    resumed = run_restarts(run_dir, cfg, 0, StopFlag(), progress=False, trainer=trainer)
    assert val_runs == []  # both validated the stop's iteration before: no validation again
    assert ckpt_lib.complete_steps(run_dir / "a" / "restart_0" / "checkpoints")[-1] == 3 * CHUNK
    for r in range(2):
        sub = json.loads((run_dir / "a" / f"restart_{r}" / "done.json").read_text())
        assert {k: v for k, v in sub.items() if k not in clock} == {k: v for k, v in expected[r].items() if k not in clock}
        assert [(e["split"], int(e["iteration"])) for e in rows(run_dir / "a" / f"restart_{r}" / "evals.csv")] == \
            [("val", CHUNK), ("val", 2 * CHUNK), ("val", 3 * CHUNK), ("test", 3 * CHUNK)]
    assert resumed["restart"] == 1 and resumed["selected"] == result["selected"]


class Concurrency:
    """What fake workers in threads log: ("start", ...), other events, ("end", ...), and the
    most of them running at once."""

    def __init__(self):
        import threading

        self.log, self.lock, self.now, self.most = [], threading.Lock(), 0, 0

    def start(self, *what):
        with self.lock:
            self.log.append(("start", *what))
            self.now += 1
            self.most = max(self.most, self.now)

    def event(self, *what):
        with self.lock:
            self.log.append(what)

    def end(self, *what):
        with self.lock:
            self.now -= 1
            self.log.append(("end", *what))


def polls_the_stop_flag(stop, seconds: float = 30.0) -> bool:
    """As a stage (or restart) does between chunks: waits for the stop flag, `seconds` at most."""
    import time

    end = time.time() + seconds
    while not stop.requested and time.time() < end:
        time.sleep(0.01)
    return stop.requested


def test_side_by_side_restarts_start_in_turn_and_an_error_stops_the_others():
    """_side_by_side: a restart begins once the one before it has run its first chunk (so the
    shared training program compiles once); no more than `width` train at once; an error in
    one sets the stop flag (the others save and return) and is raised when all have ended."""
    import time

    from terranav_jax.train.run import _side_by_side

    threads = Concurrency()
    log = threads.log

    def one(r, first_chunk_done, line):
        threads.start(r, line)
        time.sleep(0.05)
        threads.event("first chunk", r)
        first_chunk_done()
        time.sleep(0.1)
        threads.end(r)
        return {"restart": r}

    stop = StopFlag()
    assert _side_by_side([0, 1, 2], 2, one, stop) == {r: {"restart": r} for r in range(3)}
    starts = [i for i, e in enumerate(log) if e[0] == "start"]
    chunks = {e[1]: i for i, e in enumerate(log) if e[0] == "first chunk"}
    assert [log[i][1] for i in starts] == [0, 1, 2]
    assert starts[1] > chunks[0] and starts[2] > chunks[1]  # each after the one before it compiled
    assert threads.most == 2 and {log[i][2] for i in starts} <= {0, 1} and not stop.requested

    seen = {}

    def failing(r, first_chunk_done, line):
        first_chunk_done()
        if r == 1:
            raise RuntimeError("restart 1 broke")
        seen[r] = polls_the_stop_flag(stop)
        return {"restart": r, "interrupted": True}

    stop = StopFlag()
    with pytest.raises(RuntimeError, match="restart 1 broke"):
        _side_by_side([0, 1], 2, failing, stop)
    assert seen == {0: True}


def test_stages_that_do_not_load_from_one_another_train_side_by_side(tiny, frozen_pose, tmp_path, monkeypatch):
    """concurrent_stages: a stage starts once the stages it loads from are done; stages that do
    not load from one another (b and c both load a) train at once, with what one after another
    gives: the same logs, evaluations and parameters. The run's wall is scheduled from the
    stages' own: a + max(b, c) side by side, the sum one after another."""
    import threading
    import time

    from terranav_jax.train import run as run_lib

    _, trainer = tiny
    _, trainer_b = frozen_pose  # b and c: pose loaded from a and frozen, as in frozen_pose's stage b
    monkeypatch.setattr(run_lib, "make_trainer", lambda stage, net_cfg: trainer_b if stage.transfer.freeze else trainer)
    spans, lock, real = {}, threading.Lock(), run_lib.run_stage

    def timed(run_dir, cfg, index, *args, **kwargs):
        t0 = time.time()
        out = real(run_dir, cfg, index, *args, **kwargs)
        with lock:
            spans[(run_dir.parent.name, cfg.stages[index].name)] = (t0, time.time())
        return out

    monkeypatch.setattr(run_lib, "run_stage", timed)
    stages = [{"name": "a"}, {"name": "b", "load": {"pose": "a"}, "freeze": ["pose"]},
              {"name": "c", "load": {"pose": "a"}, "freeze": ["pose"]}]
    out = {}
    for width in (2, 1):
        cfg = dataclasses.replace(tiny_config(tmp_path / f"w{width}", stages=stages, eval_every=CHUNK,
                                              eval_episodes=3, select_best=True), concurrent_stages=width)
        out[width] = run_lib.run(cfg, tmp_path / f"w{width}" / "run", progress=False)
    assert run_lib.stage_dependencies(cfg) == {"a": (), "b": ("a",), "c": ("a",)}
    (a2, b2, c2), (a1, b1, c1) = ([spans[(f"w{w}", n)] for n in "abc"] for w in (2, 1))
    assert a2[1] <= min(b2[0], c2[0]) and b2[0] < c2[1] and c2[0] < b2[1]  # b and c overlapped, after a
    assert a1[1] <= b1[0] and b1[1] <= c1[0]  # one after another

    def csv_rows(path):  # without the wall clock
        with path.open() as f:
            return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]

    for name in "abc":
        one, two = (tmp_path / f"w{w}" / "run" / name for w in (1, 2))
        for log in ("iterations.csv", "evals.csv", "episodes.csv"):
            assert csv_rows(one / log) == csv_rows(two / log), (name, log)
        assert leaves_equal(ckpt_lib.load_params(one), ckpt_lib.load_params(two)), name
        assert out[1]["stages"][name]["eval"] == out[2]["stages"][name]["eval"]
    assert list(out[2]["stages"]) == ["a", "b", "c"]  # the summary in config order
    walls = {w: [out[w]["stages"][n]["wall_s"] for n in "abc"] for w in (1, 2)}
    np.testing.assert_allclose(out[1]["total_wall_s"], sum(walls[1]))
    np.testing.assert_allclose(out[2]["total_wall_s"], walls[2][0] + max(walls[2][1:]))
    assert out[2]["total_wall_s"] <= out[2]["elapsed_s"] + 1e-6
    summary = json.loads((tmp_path / "w2" / "run" / "summary.json").read_text())
    assert summary["total_wall_s"] == out[2]["total_wall_s"] and summary["concurrent_stages"] == 2


def test_the_stage_schedule_keeps_its_width_and_an_error_stops_the_others(tmp_path):
    """_schedule: in config order among the ready stages, at most `width` at once, each on a free
    line; after an error (or a stop) nothing new starts, the running ones see the stop flag,
    and the error is raised once they have ended; so is an error in recording a result (on_result).
    scheduled_wall replays the same order."""
    import time

    from terranav_jax.train.run import _schedule

    deps = {"a": (), "b": ("a",), "c": ("a",), "d": ("a",), "e": ("b", "c")}
    threads = Concurrency()
    log = threads.log

    def one(name, line):
        threads.start(name, line)
        time.sleep(0.05)
        threads.end(name)
        return {"stage": name}

    ended = []
    finished, interrupted = _schedule(list("abcde"), deps, set(), 2, one, StopFlag(), lambda n, r: ended.append(n))
    assert interrupted is None and set(finished) == set("abcde") and threads.most == 2
    starts = [e[1] for e in log if e[0] == "start"]
    assert starts[:3] == ["a", "b", "c"] and set(starts[3:]) == {"d", "e"}
    pos = lambda kind, n: next(i for i, e in enumerate(log) if e[:2] == (kind, n))  # noqa: E731
    assert pos("end", "a") < pos("start", "b") and max(pos("end", "b"), pos("end", "c")) < pos("start", "e")
    assert all(e[2] in (0, 1) for e in log if e[0] == "start") and sorted(ended) == list("abcde")
    # done stages count as finished dependencies
    log.clear()
    finished, _ = _schedule(["e"], deps, {"a", "b", "c"}, 2, one, StopFlag(), lambda n, r: None)
    assert list(finished) == ["e"]

    seen = {}

    def failing(name, line):
        if name == "b":
            time.sleep(0.02)
            raise RuntimeError("stage b broke")
        if name == "a":
            return {"stage": "a"}
        seen[name] = polls_the_stop_flag(stop)
        return {"stage": name, "interrupted": True}

    stop = StopFlag()
    with pytest.raises(RuntimeError, match="stage b broke"):
        _schedule(list("abcde"), deps, set(), 2, failing, stop, lambda n, r: None)
    assert seen == {"c": True}  # c ran beside b and stopped; d and e never started

    def summary_fails(name, result):  # as writing summary.json on a full disk does
        raise OSError("no space left on device")

    def b_ends_at_once(name, line):
        if name in "ab":
            return {"stage": name}
        seen[name] = polls_the_stop_flag(stop)
        return {"stage": name, "interrupted": True}

    seen.clear()
    stop = StopFlag()
    with pytest.raises(OSError, match="no space"):
        _schedule(list("abcde"), deps, set(), 2, b_ends_at_once, stop,
                  lambda n, r: summary_fails(n, r) if n == "b" else None)
    assert seen == {"c": True}  # recording b failed: c, beside it, saw the stop and ended first

    from terranav_jax.train.run import scheduled_wall

    cfg = tiny_config(tmp_path, stages=[{"name": "a"}] + [{"name": n, "load": {"pose": "a"}, "freeze": ["pose"]}
                                                          for n in "bcd"])
    walls = {"a": {"wall_s": 1.0}, "b": {"wall_s": 5.0}, "c": {"wall_s": 2.0}, "d": {"wall_s": 2.0}}
    assert scheduled_wall(dataclasses.replace(cfg, concurrent_stages=1), walls) == 10.0
    assert scheduled_wall(dataclasses.replace(cfg, concurrent_stages=2), walls) == 6.0  # a; b | c, d after c
    assert scheduled_wall(dataclasses.replace(cfg, concurrent_stages=3), walls) == 6.0


def test_each_restart_starts_from_its_own_listed_source(tiny, tmp_path):
    """`load.<module>: [a, c]` with two restarts: restart r loads entry r (and records it, so a
    restart resumes against its own sources); a list of the wrong length is refused by name."""
    from terranav_jax.train.rundir import check_resume, stage_record
    from terranav_jax.train.run import prepare_stage

    _, trainer = tiny
    stages = [{"name": "a"}, {"name": "c"},
              {"name": "b", "load": {"pose": "a", "policy": ["a", "c"]}, "restarts": 2, "eval_every": CHUNK,
               "eval_episodes": 3, "select_best": True}]
    cfg = tiny_config(tmp_path, stages=stages)
    run_dir = tmp_path / "run"
    sources = {}
    for i, name in enumerate(("a", "c")):  # two earlier stages with different parameters
        sources[name] = jax.device_get(initial_params(run_dir, cfg, cfg.stages[i], trainer.net_cfg,
                                                      jax.random.PRNGKey(10 + i)))
        ckpt_lib.save_params_only(run_dir / name, 1, sources[name], {"stage": name})
    assert not leaves_equal(sources["a"]["policy"], sources["c"]["policy"])
    for r, policy_source in enumerate(("a", "c")):
        _, state, _, ckpt = prepare_stage(run_dir, cfg, 2, trainer, restart=r)
        params = jax.device_get(state.full_params())
        assert leaves_equal(params["policy"], sources[policy_source]["policy"])
        assert leaves_equal(params["pose"], sources["a"]["pose"])
        ckpt.save(0, state, {"iteration": 0, "wall_s": 0.0, "stage_config": stage_record(cfg, cfg.stages[2].for_restart(r))})
        ckpt.close()
    check_resume(run_dir, cfg)  # each restart's checkpoint matches its own sources
    _, again, _, ckpt = prepare_stage(run_dir, cfg, 2, trainer, restart=1)
    ckpt.close()
    assert leaves_equal(jax.device_get(again.full_params())["policy"], sources["c"]["policy"])
    swapped = tiny_config(tmp_path, stages=stages[:2] + [{**stages[2], "load": {"pose": "a", "policy": ["c", "a"]}}])
    with pytest.raises(ConfigError, match=r"stages\[2\]\(b\).*policy"):
        check_resume(run_dir, swapped)  # a restart's sources are part of what it resumes
    with pytest.raises(ConfigError, match=r"transfer\.load\.policy: a list is one source per restart: 3 sources"):
        tiny_config(tmp_path, stages=stages[:2] + [{**stages[2], "load": {"policy": ["a", "c", "a"]}}])


# ---------------------------------------------------------------- config errors (no compile)
def test_bad_key_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"batch_sise.*did you mean 'batch_size'"):
        load_config(STAGE1, ["batch_sise=32"])
    with pytest.raises(ConfigError, match=r"stages\[0\]\.lerning_rate"):
        build_config({"stages": [{"lerning_rate": 1e-3}]})
    with pytest.raises(ConfigError, match=r"net\.lstm_hiden"):
        load_config(STAGE1, ["net.lstm_hiden=8"])


def test_loaded_encoder_needs_its_sensor_settings():
    """Stage 4 loads stage 3's point encoder: both must see the same point cloud."""
    cur = CONFIG_DIR / "curriculum.yaml"
    with pytest.raises(ConfigError, match=r"stage4_full\)\.transfer\.load\.point: stage 'stage3_point' trained its 'point' "
                                          r"encoder on other sensors\.points settings \(frame: 'heading' there"):
        load_config(cur, ["stages.2.sensors.points.frame=heading"], check_sources=False)
    both = load_config(cur, ["stages.2.sensors.points.frame=heading", "stages.3.sensors.points.frame=heading"],
                       check_sources=False)
    assert both.stages[3].sensors["points"]["frame"] == "heading"
    with pytest.raises(ConfigError, match=r"load\.image: .* sensors\.depth settings \(noise_std"):
        load_config(cur, ["stages.3.sensors.depth.noise_std=0.1"], check_sources=False)


def test_sensor_sizes_follow_the_network_and_a_different_one_is_a_config_error():
    """The replay and the encoders are sized by the network: the sensors follow net.num_points /
    image_size when unset, and an explicit size that differs is one line naming the key."""
    from terranav_jax.train.dqn import replay_row

    cur = CONFIG_DIR / "curriculum.yaml"
    with pytest.raises(ConfigError, match=r"stages\[2\]\(stage3_point\)\.sensors\.points\.n_points: 128, but the "
                                          r"network reads net\.num_points = 64"):
        load_config(cur, ["stages.2.sensors.points.n_points=128"], check_sources=False)
    with pytest.raises(ConfigError, match=r"stages\[1\]\(stage2_image\)\.sensors\.depth\.width: 64, but the network "
                                          r"reads net\.image_size = \(50, 50\)"):
        load_config(cur, ["stages.1.sensors.depth.width=64"], check_sources=False)
    cfg = load_config(cur, ["stages.2.net.num_points=128", "stages.3.net.num_points=128"], check_sources=False)
    for st in cfg.stages[2:]:
        assert resolve_sensors(cfg, st)["points"]["n_points"] == 128
        row, _ = replay_row(net_config(cfg, st), frozen=())
        chex.assert_shape(row["point"], (128, 3))


def test_pit_shaping_reaches_the_stage_env_and_is_off_by_default():
    from terranav_jax.train.dqn import stage_env_config

    assert stage_env_config(load_config(STAGE1).stages[0]).reward.r_pit == 0.0  # the paper's reward
    cfg = load_config(STAGE1, ["r_pit=1.5", "pit_far=2.5"])
    reward = stage_env_config(cfg.stages[0]).reward
    assert (reward.r_pit, reward.pit_far) == (1.5, 2.5)

def test_lattice_reading_sizes_env_and_network_and_guards_the_policy_load():
    from terranav_jax.train.dqn import stage_env_config

    cfg = load_config(STAGE1, ["lattice_reading=simultaneous"])  # Algorithm 1 as written: 21 arcs
    assert net_config(cfg, cfg.stages[0]).num_actions == 21
    assert stage_env_config(cfg.stages[0]).lattice_reading == "simultaneous"
    default = load_config(STAGE1)  # the fastest-first set: 27
    assert net_config(default, default.stages[0]).num_actions == 27
    assert stage_env_config(default.stages[0]).lattice_reading == "fastest_first"
    with pytest.raises(ConfigError, match=r"lattice_reading: must be one of"):
        load_config(STAGE1, ["lattice_reading=backwards"])
    with pytest.raises(ConfigError, match=r"stage2_image\)\.transfer\.load\.policy: stage 'stage1_pose' has other actions"):
        load_config(CONFIG_DIR / "curriculum.yaml", ["stages.1.lattice_reading=simultaneous"], check_sources=False)
    with pytest.raises(ConfigError, match=r"net\.num_actions: the action set decides it"):
        load_config(STAGE1, ["net.num_actions=5"])


def test_a_policy_loads_only_into_a_stage_with_its_control_period():
    """A policy's Q values are returns of an action held control_dt seconds: loading one into a
    stage with another period is refused by key, in-run and from a model folder."""
    with pytest.raises(ConfigError, match=r"stage2_image\)\.transfer\.load\.policy: stage 'stage1_pose' acted every "
                                          r"control_dt 0\.3 s, here 0\.1 s"):
        load_config(CONFIG_DIR / "curriculum.yaml", ["stages.1.task.control_dt=0.1"], check_sources=False)
    shipped = CONFIG_DIR.parent / "models" / "curriculum-cpu" / "stage4_full"
    stage5 = CONFIG_DIR / "stage5_mixed.yaml"
    load_config(stage5)  # the shipped model's period: accepted
    with pytest.raises(ConfigError, match=r"transfer\.load\.policy: stage 'stage4_full' acted every control_dt 0\.3 s"):
        load_config(stage5, ["task.control_dt=0.1"])
    # an encoder is a function of one observation: it loads at any period
    load_config(stage5, ["task.control_dt=0.1", "load={pose: '%s'}" % shipped, "freeze=[pose]"])


def test_resume_reads_a_key_newer_than_the_checkpoint_as_the_code_did_before_it():
    from terranav_jax.train.rundir import _stage_defaults, check_resume_config

    current = _stage_defaults()
    older = {k: v for k, v in current.items() if k not in ("lattice_reading", "goal_range")}
    # goal_range's default is what the code did before the key; lattice_reading's default changed
    with pytest.raises(ConfigError, match=r"lattice_reading: 'simultaneous' in the checkpoint, 'fastest_first' now"):
        check_resume_config(older, current, "s", 10)
    check_resume_config(older, {**current, "lattice_reading": "simultaneous"}, "s", 10)


def test_a_stage_loading_from_another_run_is_checked_against_that_runs_config(tmp_path):
    """A load source outside the run (a model folder, another run's stage) is checked as an
    in-run stage is, from its run's config.yaml, before anything compiles."""
    import shutil

    from terranav_jax.train.rundir import read_config

    shipped = CONFIG_DIR.parent / "models" / "curriculum-cpu"
    model = tmp_path / "model"
    shutil.copytree(shipped, model)
    five = CONFIG_DIR / "stage5_mixed.yaml"
    src = model / "stage4_full"
    load = f"load={{pose: '{src}', image: '{src}', point: '{src}', policy: '{src}'}}"
    cfg = load_config(five, [load])
    assert cfg.stages[0].transfer.load["policy"] == str(src)
    with pytest.raises(ConfigError, match=r"transfer\.load\.policy: stage 'stage4_full' has other actions \(lattice_reading "
                                          r"'fastest_first', here 'simultaneous'\)"):
        load_config(five, [load, "lattice_reading=simultaneous"])
    with pytest.raises(ConfigError, match=r"transfer\.load\.pose: stage 'stage4_full' saw the goal distance up to "
                                          r"goal_range 0\.0, here 15\.0"):
        load_config(five, [load, "goal_range=15"])
    with pytest.raises(ConfigError, match=r"transfer\.load\.point: .* other sensors\.points settings \(frame"):
        load_config(five, [load, "sensors.points.frame=heading"])
    # a model of the other action set (as the one-speed model shipped before) cannot be loaded as the policy
    text = (model / "config.yaml").read_text()
    (model / "config.yaml").write_text(text.replace("lattice_reading: fastest_first", "lattice_reading: simultaneous"))
    assert {s.task.lattice_reading for s in read_config(model).stages} == {"simultaneous"}
    with pytest.raises(ConfigError, match=r"load\.policy: stage 'stage4_full' has other actions \(lattice_reading "
                                          r"'simultaneous', here 'fastest_first'\)"):
        load_config(five, [load])


def test_goal_range_reaches_the_env_and_guards_pose_loads():
    from terranav_jax.train.dqn import stage_env_config

    cur = CONFIG_DIR / "curriculum.yaml"
    cfg = load_config(cur, ["goal_range=20"], check_sources=False)
    assert {stage_env_config(s).goal_range for s in cfg.stages} == {20.0}
    assert stage_env_config(load_config(STAGE1).stages[0]).goal_range == 0.0  # unlimited by default
    with pytest.raises(ConfigError, match=r"stage2_image\)\.transfer\.load\.pose: stage 'stage1_pose' saw the goal "
                                          r"distance up to goal_range 20\.0, here 0\.0"):
        load_config(cur, ["stages.0.goal_range=20"], check_sources=False)
    with pytest.raises(ConfigError, match=r"goal_range: metres in \[0, 1000\]"):
        load_config(STAGE1, ["goal_range=-1"])


def test_select_best_needs_validation_evaluations():
    with pytest.raises(ConfigError, match=r"select_best: needs eval_every > 0"):
        load_config(STAGE1, ["select_best=true", "eval_every=0"])


def test_bad_value_is_named():
    with pytest.raises(ConfigError, match=r"gamma: must be in \[0, 1\)"):
        load_config(STAGE1, ["gamma=1.5"])
    with pytest.raises(ConfigError, match=r"num_envs: expected an integer"):
        load_config(STAGE1, ["num_envs=many"])
    with pytest.raises(ConfigError, match=r"target_update"):
        load_config(STAGE1, ["stages.0.target_update=sometimes"])
    with pytest.raises(ConfigError, match=r"iterations: must be a multiple of chunk_iterations"):
        load_config(STAGE1, ["stages.0.iterations=1001"])
    with pytest.raises(ConfigError, match=r"scenario"):
        load_config(STAGE1, ["stages.0.scenario=no_such_scene"])
    with pytest.raises(ConfigError, match=r"lr_schedule: must be 'constant' or 'linear'"):
        load_config(STAGE1, ["lr_schedule=cosine"])
    with pytest.raises(ConfigError, match=r"lr_end: must be in \[0, lr"):
        load_config(STAGE1, ["lr_schedule=linear", "lr_end=0.01"])
    with pytest.raises(ConfigError, match=r"n_step: must be in \[1, 16\]"):
        load_config(STAGE1, ["n_step=0"])
    with pytest.raises(ConfigError, match=r"r_overturn: a penalty, must be <= 0"):
        load_config(STAGE1, ["r_overturn=50"])
    with pytest.raises(ConfigError, match=r"r_pit: a scale, must be >= 0"):
        load_config(STAGE1, ["r_pit=-1"])
    with pytest.raises(ConfigError, match=r"task\.reward: unknown reward 'R3\+speed': 'speed' is not a term"):
        load_config(STAGE1, ["reward=R3+speed"])
    assert load_config(STAGE1, ["reward=R3+col"]).stages[0].task.reward == "R3+col"
    with pytest.raises(ConfigError, match=r"pit_far: metres in \(0, 10\]"):
        load_config(STAGE1, ["pit_far=0"])
    with pytest.raises(ConfigError, match=r"restarts: must be >= 1"):
        load_config(STAGE1, ["restarts=0"])
    with pytest.raises(ConfigError, match=r"concurrent_restarts: must be >= 1, got 0"):
        load_config(STAGE1, ["concurrent_restarts=0"])
    with pytest.raises(ConfigError, match=r"^concurrent_stages: must be >= 1, got 0$"):
        load_config(STAGE1, ["concurrent_stages=0"])
    with pytest.raises(ConfigError, match=r"restarts: 2 restarts need select_best"):
        load_config(STAGE1, ["restarts=2", "select_best=false", "screen_episodes=0"])
    with pytest.raises(ConfigError, match=r"screen_episodes: .*need select_best"):
        load_config(STAGE1, ["screen_episodes=20", "select_best=false"])
    with pytest.raises(ConfigError, match=r"screen_episodes: a screen must be smaller than a validation"):
        load_config(STAGE1, ["select_best=true", "eval_every=50", "screen_episodes=100"])
    with pytest.raises(ConfigError, match=r"mirror: must be in \[0, 1\]"):
        load_config(STAGE1, ["mirror=1.5"])
    with pytest.raises(ConfigError, match=r"learner.mirror: mirrored transitions need the replay learner"):
        load_config(STAGE1, ["mirror=0.5", "algorithm=pqn"])
    with pytest.raises(ConfigError, match=r"control_dt: seconds in \[0.02, 1\], a multiple of the physics timestep"):
        load_config(STAGE1, ["control_dt=0.25"])
    with pytest.raises(ConfigError, match=r"screen_margin: must be in \[0, 1\]"):
        load_config(STAGE1, ["screen_margin=2"])
    with pytest.raises(ConfigError, match=r"screen_floor: must be in \[0, 1\]"):
        load_config(STAGE1, ["select_best=true", "eval_every=50", "screen_episodes=20", "screen_floor=1.5"])


def test_linear_lr_schedule_falls_to_lr_end():
    from terranav_jax.train.dqn import learning_rate

    stage = load_config(STAGE1, ["lr_schedule=linear", "lr=1e-3", "lr_end=1e-4", "iterations=1000",
                                 "updates_per_iteration=2"]).stages[0]
    schedule = learning_rate(stage, start_rows=200)  # 800 update rounds x 2 gradient steps
    np.testing.assert_allclose([schedule(0), schedule(800), schedule(1600), schedule(5000)],
                               [1e-3, 5.5e-4, 1e-4, 1e-4], rtol=1e-5)
    assert learning_rate(load_config(STAGE1, []).stages[0]) == 1e-3  # Table III: constant


def test_broken_stage_link_is_named(tmp_path):
    from terranav_jax.train.rundir import check_stage_paths
    from terranav_jax.train.run import run

    cfg = tiny_config(tmp_path)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    check_stage_paths(run_dir, cfg)  # nothing there yet: fine
    (run_dir / "a").symlink_to(tmp_path / "gone")
    with pytest.raises(ConfigError, match=r"a: a symlink to .*gone.*, which does not exist"):
        run(cfg, run_dir, progress=False)  # refused before any stage trains or compiles
    assert not (tmp_path / "gone").exists()


def test_missing_checkpoint_is_named(tmp_path):
    missing = tmp_path / "nothing_here"
    with pytest.raises(ConfigError, match=r"load\.pose: no checkpoint at"):
        tiny_config(tmp_path, stages=[{"name": "b", "load": {"pose": str(missing)}, "freeze": ["pose"]}])
    with pytest.raises(ConfigError, match=r"freeze: module 'pose' is frozen but not loaded"):
        tiny_config(tmp_path, stages=[{"name": "b", "freeze": ["pose"]}])


def test_cli_reports_config_errors_before_compiling(monkeypatch, capsys):
    from terranav_jax.train import __main__ as cli
    from terranav_jax.train import run as run_mod

    monkeypatch.setattr(run_mod, "run", lambda *a, **k: pytest.fail("training started on a bad config"))
    assert cli.main(["--config", str(STAGE1), "gamma=2"]) == 2
    assert "gamma" in capsys.readouterr().err
    assert cli.main(["--config", "does/not/exist.yaml"]) == 2
    assert "does/not/exist.yaml" in capsys.readouterr().err
    assert cli.main(["--config", str(STAGE1), "--dry-run", "iterations=500"]) == 0
    assert "iterations: 500" in capsys.readouterr().out


def test_sections_compose_by_base_and_overrides_take_the_shorthand(tmp_path):
    """`base: FILE` under a run and `base: FILE#STAGE` / `#STAGE` under a stage put another config
    under this one, a section key at a time; `batch_size=64` is `learner.batch_size=64`; a section
    key written flat in a file is refused, naming its section; a base cycle is named."""
    (tmp_path / "parent.yaml").write_text(yaml.safe_dump({
        "seed": 7, "defaults": {"learner": {"batch_size": 64, "gamma": 0.95}},
        "stages": [{"name": "p1", "task": {"scenario": "flat_obstacle", "reward": "R2"},
                    "collection": {"iterations": 500, "chunk_iterations": 250, "checkpoint_every": 250}}]}))
    (tmp_path / "child.yaml").write_text(yaml.safe_dump({
        "base": "parent.yaml", "name": "child",
        "stages": [{"name": "c1", "base": "parent.yaml#p1", "learner": {"gamma": 0.5}},
                   {"name": "c2", "base": "#c1", "task": {"reward": "R1"}}]}))
    cfg = load_config(tmp_path / "child.yaml", check_sources=False)
    c1, c2 = cfg.stages
    assert cfg.seed == 7 and cfg.name == "child"
    assert (c1.task.scenario, c1.task.reward, c1.collection.iterations) == ("flat_obstacle", "R2", 500)
    assert (c1.learner.batch_size, c1.learner.gamma) == (64, 0.5)  # the parent's defaults, then c1's own key
    assert (c2.task.scenario, c2.task.reward, c2.learner.gamma) == ("flat_obstacle", "R1", 0.5)
    short = load_config(tmp_path / "child.yaml", ["batch_size=16", "stages.c2.learner.gamma=0.25"], check_sources=False)
    assert [s.learner.batch_size for s in short.stages] == [16, 16] and short.stages[1].learner.gamma == 0.25
    assert short.stages[0].learner.gamma == 0.5
    (tmp_path / "flat.yaml").write_text(yaml.safe_dump({"stages": [{"name": "a", "batch_size": 64}]}))
    with pytest.raises(ConfigError, match=r"stages\[0\]\.batch_size: a learner key: write it as learner:"):
        load_config(tmp_path / "flat.yaml", check_sources=False)
    (tmp_path / "loop.yaml").write_text(yaml.safe_dump({"base": "loop.yaml"}))
    with pytest.raises(ConfigError, match=r"base: .*loop.yaml.* is its own base"):
        load_config(tmp_path / "loop.yaml", check_sources=False)
    (tmp_path / "missing.yaml").write_text(yaml.safe_dump({"stages": [{"name": "a", "base": "parent.yaml#nope"}]}))
    with pytest.raises(ConfigError, match=r"stages\[0\]\.base: no stage 'nope' in parent.yaml"):
        load_config(tmp_path / "missing.yaml", check_sources=False)


def test_a_run_folder_from_before_the_sections_still_reads(tmp_path):
    """A run's config.yaml written before the config had sections (every stage key alone) is
    read by the one run-folder reader as the same config in sections: old runs evaluate,
    report and resume."""
    from terranav_jax.train.rundir import open_run

    (tmp_path / "config.yaml").write_text(yaml.safe_dump({"name": "old", "net_preset": "cpu", "stages": [
        {"name": "s", "scenario": "flat_obstacle", "modalities": ["pose", "image"], "reward": "R2",
         "load": {"pose": "runs/x/stage1_pose"}, "freeze": ["pose"], "num_envs": 16, "batch_size": 32,
         "gamma": 0.95, "buffer_size": 5000, "eval_every": 50, "sensors": {}, "net": {}}]}))
    (st,) = open_run(tmp_path).config.stages
    assert (st.task.scenario, st.task.reward, st.transfer.freeze, st.collection.num_envs) == \
        ("flat_obstacle", "R2", ("pose",), 16)
    assert (st.learner.batch_size, st.learner.gamma, st.replay.buffer_size, st.selection.eval_every) == \
        (32, 0.95, 5000, 50)
    assert st.transfer.load == {"pose": "runs/x/stage1_pose"}


def test_stage_files_are_the_curriculums_stages():
    """configs/stage*.yaml take their stage from the curriculum by `base:` (only the sources of
    `transfer.load` differ), so running a stage alone trains it with the curriculum's settings."""
    from terranav_jax.train.config import flat_stage, to_dict

    cur = {s["name"]: flat_stage(s) for s in to_dict(load_config(CONFIG_DIR / "curriculum.yaml",
                                                                 check_sources=False))["stages"]}
    for name in cur:
        (alone,) = to_dict(load_config(CONFIG_DIR / f"{name}.yaml", check_sources=False))["stages"]
        alone = flat_stage(alone)
        assert {k for k in cur[name] if cur[name][k] != alone[k]} <= {"load"}, name


def test_shipped_pose_config_validates():
    cfg = load_config(STAGE1, check_sources=False)
    (st,) = cfg.stages
    assert (st.task.scenario, st.task.reward, st.task.r_goal, st.task.modalities, st.learner.batch_size) == ("flat_open", "R1", 500.0, ("pose",), 1024)
    assert cfg.net_preset == "cpu" and st.transfer.load == {} and st.transfer.freeze == ()


def test_shipped_sensor_configs_validate():
    from terranav_jax.env import sensors

    if not hasattr(sensors, "make_sense_fn"):
        pytest.skip("terranav_jax.env.sensors has no make_sense_fn yet: the env cannot sense")
    for name in ("curriculum", "stage2_image", "stage3_point", "stage4_full", "stage5_mixed", "nonseparated"):
        load_config(CONFIG_DIR / f"{name}.yaml", check_sources=False)
    cfg = load_config(CONFIG_DIR / "curriculum.yaml", check_sources=False)
    assert [s.name for s in cfg.stages] == ["stage1_pose", "stage2_image", "stage3_point", "stage4_full"]
    assert [s.task.scenario for s in cfg.stages] == ["flat_open", "flat_obstacle", "rugged_open", "rugged_obstacle"]
    assert [s.task.reward for s in cfg.stages] == ["R1", "R2", "R3+col", "R"]
    assert [s.transfer.freeze for s in cfg.stages] == [(), ("pose",), ("pose",), ("pose", "image", "point")]
    assert cfg.stages[3].transfer.load == {"pose": "stage1_pose", "image": "stage2_image", "point": "stage3_point",
                                           "policy": "stage3_point"}  # both restarts from stage 3's policy
    assert [s.transfer.load.get("policy") for s in cfg.stages[:3]] == [None, "stage1_pose", "stage1_pose"]
    assert [cfg.stages[3].for_restart(r).transfer.load["policy"] for r in range(cfg.stages[3].selection.restarts)] \
        == ["stage3_point", "stage3_point"]
    assert cfg.stages[3].selection.screen_floor == 0.7 and cfg.stages[3].selection.restarts == 2
    assert [s.learner.batch_size for s in cfg.stages] == [1024, 32, 32, 32]
    # every stage steps at least 128 envs (issue 22), at the replay ratios the header gives
    assert [s.collection.num_envs for s in cfg.stages] == [256, 128, 128, 128]
    assert [s.learner.batch_size * s.learner.updates_per_iteration / s.collection.num_envs for s in cfg.stages] \
        == [16, 2, 4, 4]
    (five,) = load_config(CONFIG_DIR / "stage5_mixed.yaml", check_sources=False).stages  # stage 4 on a mixture
    assert (five.task.scenario, five.task.reward, five.transfer.freeze) == ("train_mixed", "R", ("pose", "image", "point"))
    assert five.learner.gamma == cfg.stages[3].learner.gamma and five.learner.lr == 3e-4
    # the sensors are sized for the network (cpu preset: 50 x 50 depth, 64 points)
    from terranav_jax.train.dqn import stage_env_config

    sens = stage_env_config(cfg.stages[3]).sensors
    net = net_config(cfg, cfg.stages[3])
    assert (sens.depth.height, sens.depth.width) == tuple(net.image_size) and sens.points.n_points == net.num_points
    assert stage_env_config(cfg.stages[1]).sensors.points is None  # stage 2 computes no point cloud
    with pytest.raises(ConfigError, match=r"sensors\.depth\.hieght"):
        load_config(CONFIG_DIR / "stage2_image.yaml", ["sensors.depth.hieght=10"], check_sources=False)
    with pytest.raises(ConfigError, match=r"sensors\.points: PointConfig\.box_forward must be in"):
        load_config(CONFIG_DIR / "stage3_point.yaml", ["sensors.points.box_forward=4"], check_sources=False)
    non = load_config(CONFIG_DIR / "nonseparated.yaml", check_sources=False)
    assert non.stages[0].transfer.freeze == () and non.stages[0].transfer.load == {} and non.stages[0].task.scenario == "rugged_obstacle"
    # Table IV's comparison: stage 4's learner and selection, at least the whole curriculum's env steps
    from terranav_jax.report.plan import budget
    from terranav_jax.train.config import to_dict

    assert budget(non) >= budget(cfg)
    for section in ("learner", "selection", "replay"):
        assert to_dict(non)["stages"][0][section] == to_dict(cfg)["stages"][3][section], section


def test_an_interrupted_stage_waits_for_its_evaluation_compile(tiny, tmp_path, monkeypatch):
    """Ctrl-C while the greedy evaluation still compiles in its thread: the stage saves and
    returns only once that compile is done (a process that exits mid-compile is aborted)."""
    import threading

    from terranav_jax.train import run as run_mod

    class SlowCompile:  # stands in for the Evaluator: a compile that lasts until waited for
        thread = None
        done = threading.Event()

        def compile_async(self, *args):
            self.thread = threading.Thread(target=self.done.wait, args=(60.0,))
            self.thread.start()

        def compiling(self):
            return self.thread.is_alive()

        def wait(self):
            self.done.set()  # (a real compile just ends; this one ends when waited for)
            self.thread.join()

    fake = SlowCompile()
    monkeypatch.setattr(run_mod, "evaluator", lambda *args, **kw: fake)
    _, trainer = tiny
    cfg = tiny_config(tmp_path, iterations=3 * CHUNK, eval_episodes=4, eval_every=100 * CHUNK)
    stop = StopFlag()
    stop.requested = True
    out = run_stage(tmp_path / "run", cfg, 0, stop, progress=False, trainer=trainer)
    assert out["interrupted"] and fake.thread is not None and not fake.compiling()


def test_ctrl_c_requests_a_clean_stop_then_aborts():
    import os
    import signal

    before = signal.getsignal(signal.SIGINT)  # default_int_handler, or SIG_IGN under nohup / `&`
    with StopFlag() as stop:
        assert signal.getsignal(signal.SIGINT) is not before
        os.kill(os.getpid(), signal.SIGINT)  # first Ctrl-C: only a request (saved after the chunk)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):  # second Ctrl-C: abort at once
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before  # the previous handler is restored


# ---------------------------------------------------------------- issue-6 baselines
BASELINES = {  # configs/baselines/<file>: (network variant, training scene, reward)
    "difenet": ("pose_image", "flat_obstacle", "R2"),
    "difenet_no_lstm": ("difenet_no_lstm", "flat_obstacle", "R2"),
    "vgg16": ("vgg16", "flat_obstacle", "R2"),
    "resnet18": ("resnet18", "flat_obstacle", "R2"),
    "resnet50": ("resnet50", "flat_obstacle", "R2"),
    "laser_only": ("laser_only", "rugged_obstacle", "R"),
    "rgb_only": ("rgb_only", "rugged_obstacle", "R"),
    "pose_image": ("pose_image", "rugged_obstacle", "R"),
    "pose_point": ("pose_point", "rugged_obstacle", "R"),
    "pose_image_point": ("pose_image_point", "rugged_obstacle", "R"),
}


def test_baseline_configs_validate():
    from terranav_jax.evaluate import variant_name
    from terranav_jax.report import tables as T
    from terranav_jax.train.dqn import stage_env_config

    files = sorted(p.stem for p in (CONFIG_DIR / "baselines").glob("*.yaml"))
    assert files == sorted(BASELINES)
    for name, (variant, scenario, reward) in BASELINES.items():
        cfg = load_config(CONFIG_DIR / "baselines" / f"{name}.yaml", check_sources=False)
        (st,) = cfg.stages
        net = net_config(cfg, st)
        assert variant_name(net) == variant, name
        assert (st.task.scenario, st.task.reward, st.task.r_goal, cfg.net_preset) == (scenario, reward, 1000.0, "cpu"), name
        assert "pose" in st.transfer.freeze and "pose" in st.transfer.load, name  # the shared frozen stage-1 pose module
        assert st.collection.num_envs == 32 and st.learner.batch_size == 32, name
        assert (750 if name == "resnet50" else 1500) <= st.collection.iterations <= 3000, name  # cut: ResNet50 is slow
        # the report finds each run by its name (Table VI / VII rows)
        table_runs = T.TABLE_VI_RUNS if scenario == "flat_obstacle" else T.TABLE_VII_RUNS
        assert table_runs[variant] == cfg.name, name
        sens = stage_env_config(st).sensors
        assert set(sens.modalities) == {config_sensor for m, config_sensor in
                                        (("image", "depth"), ("point", "points"), ("laser", "laser"),
                                         ("rgb", "rgb")) if m in st.task.modalities}, name
        if sens.laser is not None:
            assert sens.laser.n_beams == net.num_beams == 10
        if sens.rgb is not None:
            assert (sens.rgb.height, sens.rgb.width) == tuple(net.image_size)
    with pytest.raises(ConfigError, match=r"sensors\.laser\.n_beam"):
        load_config(CONFIG_DIR / "baselines" / "laser_only.yaml", ["sensors.laser.n_beam=5"], check_sources=False)
    with pytest.raises(ConfigError, match=r"freeze: module 'laser' is frozen but not loaded"):  # a real module
        load_config(CONFIG_DIR / "baselines" / "rgb_only.yaml", ["modalities=[pose,laser]", "freeze=[pose,laser]"],
                    check_sources=False)


TINY_IMAGE = {"image_size": [14, 14], "conv_channels": [4, 4, 4], "conv_strides": [2, 1, 1], "image_fc": 8,
              "image_features": 8, "laser_hidden": [8, 8]}


def test_laser_and_rgb_modalities_train_round_trip(tmp_path):
    """The Laser-only / RGB-only baselines' modalities, in ONE tiny stage (one compile): the env
    senses both, the replay stores them, the stage trains (learner updates happen) and
    checkpoints, and the checkpoint loads back as a greedy policy that reads both. (No evaluation
    here: the rollout is the same for any observation dict, test_queue_evaluation_*; its compile
    would double this test.) The shipped laser_only / rgb_only configs and their variant names:
    test_baseline_configs_validate."""
    from terranav_jax.evaluate import checkpoint_policy
    from terranav_jax.train.config import to_dict

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
    cfg = tiny_config(tmp_path, modalities=["pose", "laser", "rgb"], reward="R", scenario="flat_obstacle",
                      iterations=CHUNK, eval_episodes=0, stages=[{"name": "a", "net": {"use_lstm": False,
                                                                                        **TINY_IMAGE}}])
    st = cfg.stages[0]
    net = net_config(cfg, st)
    trainer = make_train(st, net)
    obs = jax.eval_shape(trainer.env.reset, jax.random.PRNGKey(0)).obs
    assert tuple(obs["laser"].shape) == (10,) and tuple(obs["rgb"].shape) == (14, 14, 3)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text(json.dumps(to_dict(cfg)))  # as `run` writes it (JSON is YAML)
    result = run_stage(tmp_path / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
    assert not result.get("interrupted")
    params = ckpt_lib.load_params(tmp_path / "run" / "a")
    assert {"laser", "rgb", "policy"} <= set(params)
    with (tmp_path / "run" / "a" / "iterations.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == CHUNK and int(rows[-1]["grad_steps"]) > 0  # the learner did update
    policy = checkpoint_policy(tmp_path / "run")
    assert {"laser", "rgb"} <= set(policy.obs_keys)
    assert policy.train_scenario == "flat_obstacle" and policy.run_name == "tiny"


def test_runs_that_differ_only_outside_the_programs_share_one_trainer(tmp_path, monkeypatch):
    """learners.make_trainer keeps trainers by the stage's program: another name, load source or
    selection (a plan's seeds and rows) reuses the trainer, its traced and compiled chunk;
    any other key (here the learning rate) builds a new one, and so does keep=False (the
    benchmark). (Building is stubbed: the test is about which stages share; the tiny plan of
    test_reproduce.py trains four runs on one kept trainer.)"""
    from types import SimpleNamespace
    from typing import NamedTuple

    from terranav_jax.train import learners

    class Built(NamedTuple):
        stage: object
        chunk: object

    monkeypatch.setattr(learners, "_KEPT", type(learners._KEPT)())
    monkeypatch.setattr(learners, "_build", lambda stage, *a: Built(stage, SimpleNamespace()))
    stages = [{"name": "a"}, {"name": "b", "load": {"pose": "a"}, "eval_episodes": 5}, {"name": "c", "lr": 5e-4},
              {"name": "d", "freeze": ["pose"], "load": {"pose": "a"}}]
    cfg = tiny_config(tmp_path, stages=stages)
    a, b, c, d = (learners.make_trainer(st, net_config(cfg, st)) for st in cfg.stages)
    assert a.chunk is b.chunk and b.stage is cfg.stages[1]  # shared, carrying the stage it was asked for
    assert len({id(t.chunk) for t in (a, c, d)}) == 3
    assert learners.make_trainer(cfg.stages[0], net_config(cfg, cfg.stages[0]), keep=False).chunk is not a.chunk
    for st in cfg.stages:  # at most KEEP kept, the oldest dropped first
        learners.make_trainer(dataclasses.replace(st, learner=dataclasses.replace(st.learner, gamma=0.5)),
                              net_config(cfg, st))
    assert len(learners._KEPT) == learners.KEEP
    assert learners.make_trainer(cfg.stages[0], net_config(cfg, cfg.stages[0])).chunk is not a.chunk


def test_log_lines_from_threads_stay_whole(monkeypatch):
    """Restarts side by side log from threads: each line reaches stderr whole, even when the
    stream lets another thread run between writes (a print's text and newline are two)."""
    import io
    import sys
    import threading
    import time

    from terranav_jax.train.logs import say

    class Yielding(io.StringIO):
        def write(self, s):
            time.sleep(0.0005)  # hand the GIL to the other threads between writes
            return super().write(s)

    out = Yielding()
    monkeypatch.setattr(sys, "stderr", out)
    msgs = [f"[stage3_point/restart_{i}] iteration 250: " + "x" * 40 for i in range(4)]
    threads = [threading.Thread(target=lambda m=m: [say(m) for _ in range(25)]) for m in msgs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    lines = out.getvalue().split("\n")
    assert lines[-1] == "" and len(lines) == 101
    assert {line: lines.count(line) for line in set(lines[:-1])} == {m: 25 for m in msgs}
