"""The MJX UGV environment: API, physics against native MuJoCo, rewards, terminations."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from terranav_jax.env import make_env
from terranav_jax.env import rewards as R
from terranav_jax.env.vec import VecEnv

N = 4  # one batch size for every compiled batched function in this file


@pytest.fixture(scope="module")
def flat_env():
    return make_env("flat_open", config=None)


@pytest.fixture(scope="module")
def flat_step(flat_env):
    return jax.jit(flat_env.transition)


@pytest.fixture(scope="module")
def rugged_env():
    return make_env("rugged_obstacle")


def _drive(env, step, state, cmd, seconds):
    traj = []
    for _ in range(int(round(seconds / env.config.control_dt))):
        state = step(state, jnp.asarray(cmd, jnp.float32))
        traj.append(state)
    return state, traj


# ---------------------------------------------------------------- API
@pytest.fixture(scope="module")
def rugged_vec(rugged_env):
    """(VecEnv, jitted step) of N rugged_obstacle envs: one compiled step for the file."""
    venv = VecEnv(rugged_env, N)
    return venv, jax.jit(chex.assert_max_traces(venv.step, n=1))


def test_reset_and_step_shapes_under_jit_and_vmap(rugged_vec):
    venv, step = rugged_vec
    state = jax.jit(venv.reset)(jax.random.PRNGKey(0)).env
    chex.assert_shape(state.obs["pose"], (N, 4, 4))
    chex.assert_type(state.obs["pose"], jnp.float32)
    actions = jnp.zeros((N,), jnp.int32)
    vs = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    for _ in range(3):
        vs = step(vs, actions)
    state = vs.env
    chex.assert_shape([state.reward, state.done], (N,))
    chex.assert_type(state.reward, jnp.float32)
    assert state.done.dtype == jnp.bool_
    for key in ("success", "overturn", "collision", "travelled", "speed", "valid"):
        chex.assert_shape(state.metrics[key], (N,))
    assert bool(jnp.all(jnp.isfinite(state.reward)))
    assert float(state.metrics["travelled"].max()) > 0.0


# ---------------------------------------------------------------- vehicle tracking
def test_full_speed_command_reaches_point_nine_within_one_second(flat_env, flat_step):
    state = flat_env.reset(jax.random.PRNGKey(1))
    state, _ = _drive(flat_env, flat_step, state, (1.0, 0.0), 1.0)
    assert float(state.obs["pose"][-1, 2]) >= 0.9


def test_half_speed_half_turn_circles_with_radius_one_metre(flat_env, flat_step):
    state = flat_env.reset(jax.random.PRNGKey(2))
    state, traj = _drive(flat_env, flat_step, state, (0.5, 0.5), 16.0)
    xy = np.array([np.asarray(s.data.qpos[:2]) for s in traj[30:]])  # after the transient
    # Least-squares circle fit: x^2 + y^2 = 2ax + 2by + c.
    A = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    a, b, c = np.linalg.lstsq(A, (xy**2).sum(1), rcond=None)[0]
    radius = np.sqrt(c + a * a + b * b)
    assert 0.8 <= radius <= 1.2, radius


# ---------------------------------------------------------------- against native MuJoCo
@pytest.mark.parametrize("wheel_contact", ["mjx", "mjx2", "closest"])
def test_mjx_matches_native_mujoco_for_two_seconds(rugged_env, wheel_contact):
    """MJX (its own sphere-hfield collider cut to two contacts a wheel, the default; its own
    four; or one closest-point contact per wheel, env/contact.py) against native mj_step (its own multi-contact collider) on 8 rugged worlds,
    2 s of (0.8, 0.2) each: float32 against float64 over rough terrain diverge slowly, so the
    bound is on the spread: median gap under 5 cm, none over 16 cm (over 20 worlds: MJX's own
    collider median 3.1 / worst 15.7 cm, the closest-point one 3.8 / 10.3 cm)."""
    import dataclasses

    env = rugged_env
    if wheel_contact != env.config.wheel_contact:
        env = make_env("rugged_obstacle", config=dataclasses.replace(env.config, wheel_contact=wheel_contact))
    step, reset = jax.jit(env.transition), jax.jit(env.reset)
    cmd = np.array([0.8, 0.2], np.float32)
    gaps, moved = [], []
    for seed in range(3, 11):
        state = reset(jax.random.PRNGKey(seed))
        m, d = env.to_mujoco(state)
        assert np.allclose(d.qpos, np.asarray(state.data.qpos), atol=1e-6)
        start = d.qpos[:2].copy()
        integral = np.asarray(state.info["drive_integral"])
        for _ in range(20):  # 2 s
            state = step(state, jnp.asarray(cmd))
            integral = env.native_step(m, d, cmd, integral)
        gaps.append(np.linalg.norm(np.asarray(state.data.qpos[:3]) - d.qpos[:3]))
        moved.append(np.linalg.norm(d.qpos[:2] - start))
    assert np.median(gaps) < 0.05 and max(gaps) < 0.16, gaps
    assert min(moved) > 0.5, moved
    per_wheel = {"mjx": 4, "mjx2": 2, "closest": 1}[wheel_contact]
    assert state.data._impl.contact.dist.shape[0] == 4 * per_wheel


def test_wheel_contact_is_chosen_per_thread():
    """Two threads in interleaved `wheel_contact` blocks (as the trainer traces stages and
    restarts side by side) each size their contacts with their own collider, while the other's
    block opens and after it closes; outside any block MJX's own is used."""
    import threading

    import mujoco
    from mujoco import mjx

    from terranav_jax.env import contact
    from terranav_jax.env.model import ModelSpec, load_model

    m = load_model(ModelSpec())
    ncon = lambda: mjx.put_data(m, mujoco.MjData(m), impl="jax")._impl.ncon  # noqa: E731
    entered, other_inside, left = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def first():  # opens "mjx2", reads while the other's "closest" block is open, leaves first
        with contact.wheel_contact("mjx2"):
            entered.set()
            other_inside.wait(10)
            seen["mjx2 while the other is inside"] = ncon()
        left.set()

    def second():
        entered.wait(10)
        with contact.wheel_contact("closest"):
            other_inside.set()
            left.wait(10)
            seen["closest after the other left"] = ncon()

    threads = [threading.Thread(target=f) for f in (first, second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert seen == {"mjx2 while the other is inside": 8, "closest after the other left": 4}  # 4 wheels x 2, x 1
    assert ncon() == 16  # MJX's own: 4 wheels x 4


def test_mjx2_is_mjx_s_collider_cut_to_two_contacts_a_wheel(rugged_env):
    """`wheel_contact="mjx2"` gives exactly the first two of MJX's four contacts a wheel (distance,
    position, frame) in every state; where no wheel has more than two in contact, the physics
    step (MJX's constraint solve over 32 rows instead of 64) gives the same accelerations; and
    states with three or four are rare (under 5 % of wheels here, ~1 % in the benchmark's
    driving, docs/experiments.md)."""
    from mujoco import mjx

    from terranav_jax.env import contact

    env = make_env("rugged_obstacle", config=dataclasses.replace(rugged_env.config, wheel_contact="mjx"))
    env2 = make_env("rugged_obstacle", config=dataclasses.replace(rugged_env.config, wheel_contact="mjx2"))
    step = jax.jit(env.transition)
    forward = {kind: jax.jit(lambda m, d: mjx.forward(m, d)) for kind in ("mjx", "mjx2")}

    def run(kind, m, d):
        with contact.wheel_contact(kind):  # the collider is read while tracing (the first call)
            return forward[kind](m, d)

    checked_step, wheels, crowded = 0, 0, 0
    for seed in range(8):
        key = jax.random.PRNGKey(100 + seed)
        state = env.reset(key)
        for t in range(4):
            state = step(state, jnp.asarray([0.8, 0.4 * (t % 3 - 1)], jnp.float32))
        world = state.info["world"]
        model = env.mjx_model.replace(hfield_data=(world.hf.z / world.hf.z_max).ravel())
        data2 = env2.reset(key).data.replace(qpos=state.data.qpos, qvel=state.data.qvel, ctrl=state.data.ctrl,
                                             act=state.data.act, qacc_warmstart=state.data.qacc_warmstart)
        d4, d2 = run("mjx", model, state.data), run("mjx2", model, data2)
        c4, c2 = d4._impl.contact, d2._impl.contact
        chex.assert_shape(c2.dist, (8,))
        chex.assert_trees_all_close((c2.dist.reshape(4, 2), c2.pos.reshape(4, 2, 3), c2.frame.reshape(4, 2, 3, 3)),
                                    (c4.dist.reshape(4, 4)[:, :2], c4.pos.reshape(4, 4, 3)[:, :2],
                                     c4.frame.reshape(4, 4, 3, 3)[:, :2]), atol=1e-6)
        active = np.asarray(c4.dist.reshape(4, 4) < 0).sum(1)
        wheels += 4
        crowded += int((active > 2).sum())
        if (active <= 2).all() and active.sum() > 0:  # on the ground, no wheel with three or four
            chex.assert_trees_all_close(d2.qacc, d4.qacc, atol=1e-4, rtol=1e-4)
            checked_step += 1
    assert checked_step >= 4, checked_step
    assert crowded <= 0.05 * wheels + 1, (crowded, wheels)


def test_to_mujoco_writes_terrain_and_obstacles(rugged_env):
    state = rugged_env.reset(jax.random.PRNGKey(4))
    m, d = rugged_env.to_mujoco(state)
    world = state.info["world"]
    # A vertical ray onto the terrain away from obstacles hits the generated surface.
    from terranav_jax.env.world import height_at

    geomid = np.zeros(1, np.int32)
    for x, y in [(3.3, -2.1), (-7.7, 5.4), (0.1, 0.2)]:
        dist = mujoco.mj_ray(m, d, np.array([x, y, 10.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        if m.geom_type[geomid[0]] == mujoco.mjtGeom.mjGEOM_HFIELD:
            assert abs((10.0 - dist) - float(height_at(world.hf, x, y))) < 1e-3
    active = np.asarray(world.obstacles.active)
    assert active.any()
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{int(np.argmax(active))}")
    np.testing.assert_allclose(m.geom_pos[gid], np.asarray(world.obstacles.pos[np.argmax(active)]), atol=1e-5)


# ---------------------------------------------------------------- rewards, by hand
def test_r_dis_by_hand():
    # 10.05 m -> 9.85 m crosses one 0.2 m bin towards the goal: +5.
    assert float(R.r_dis(9.85, 10.05)) == pytest.approx(5.0)
    # Moving away by two bins: -10. No bin crossed: 0.
    assert float(R.r_dis(10.45, 10.05)) == pytest.approx(-10.0)
    assert float(R.r_dis(10.01, 10.05)) == pytest.approx(0.0)


def test_r_target_obs_col_rp_by_hand():
    assert float(R.r_target(0.99, 500.0)) == 500.0 and float(R.r_target(1.01, 500.0)) == 0.0
    assert float(R.r_obs(2.0)) == pytest.approx(-np.exp(3.0) / 3.0)
    assert float(R.r_obs(0.8)) == pytest.approx(-np.exp(4.2) / 3.0)
    assert float(R.r_obs(5.0)) == 0.0 and float(R.r_obs(0.79)) == 0.0
    assert float(R.r_col(0.79)) == -200.0 and float(R.r_col(0.8)) == 0.0
    assert float(R.r_rp(10.0, -10.0)) == 0.0
    assert float(R.r_rp(15.0, 0.0)) == -2.0
    assert float(R.r_rp(-25.0, 20.0)) == -12.0
    assert float(R.r_rp(21.0, -21.0)) == -20.0


def test_stage_reward_presets_switch_terms_off():
    cfg = R.RewardConfig(terms=R.PRESETS["R1"], r_goal=500.0)
    terms, total = R.reward_terms(cfg, jnp.float32(0.5), jnp.float32(0.9), jnp.float32(0.5),
                                  jnp.float32(25.0), jnp.float32(0.0))
    assert float(terms["col"]) == 0.0 and float(terms["rp"]) == 0.0
    assert float(total) == pytest.approx(500.0 + 10.0)
    with pytest.raises(ValueError, match="unknown term"):
        R.RewardConfig(terms=("dis", "speed"))


def test_a_reward_is_a_preset_with_terms_added():
    assert R.terms_for("R3") == R.PRESETS["R3"] == ("dis", "target", "rp")
    assert R.terms_for("R3+col") == ("dis", "target", "col", "rp")  # in TERMS order
    assert R.terms_for("R1+rp+col") == ("dis", "target", "col", "rp")
    assert R.terms_for("R+col") == R.PRESETS["R"]
    # a collision (d_obs < 0.8) costs r_col under R3+col and nothing under R3
    args = (jnp.float32(3.0), jnp.float32(3.0), jnp.float32(0.5), jnp.float32(0.0), jnp.float32(0.0))
    _, plain = R.reward_terms(R.RewardConfig(terms=R.terms_for("R3")), *args)
    terms, with_col = R.reward_terms(R.RewardConfig(terms=R.terms_for("R3+col")), *args)
    assert float(terms["col"]) == -200.0 and float(with_col) == float(plain) - 200.0
    with pytest.raises(ValueError, match="'R5' is not a preset"):
        R.terms_for("R5")
    with pytest.raises(ValueError, match="'speed' is not a term"):
        R.terms_for("R3+speed")


def test_overturn_penalty_is_off_by_default_and_booked_under_rp():
    args = (jnp.float32(3.0), jnp.float32(3.0), jnp.float32(9.0), jnp.float32(35.0), jnp.float32(0.0))
    paper = R.RewardConfig(terms=R.PRESETS["R3"])
    terms, total = R.reward_terms(paper, *args)
    assert R.add_overturn_penalty(paper, terms, total, jnp.bool_(True)) == (terms, total)  # eqs. 6-16 only
    shaped = R.RewardConfig(terms=R.PRESETS["R3"], r_overturn=-200.0)
    t2, total2 = R.add_overturn_penalty(shaped, terms, total, jnp.bool_(True))
    assert float(t2["rp"]) == float(terms["rp"]) - 200.0 == -210.0
    assert float(total2) == float(total) - 200.0
    t3, total3 = R.add_overturn_penalty(shaped, terms, total, jnp.bool_(False))
    assert float(total3) == float(total) and float(t3["rp"]) == -10.0
    no_rp = R.RewardConfig(terms=R.PRESETS["R2"], r_overturn=-200.0)  # only where the rp term is on
    terms2, tot = R.reward_terms(no_rp, *args)
    assert float(R.add_overturn_penalty(no_rp, terms2, tot, jnp.bool_(True))[1]) == float(tot)



def _pits(*rows):
    """World.features with the given pit rows (x, y, radius, depth, aspect, active)."""
    f = np.zeros((4, 3, 6), np.float32)
    f[..., 4] = 1.0
    for i, r in enumerate(rows):
        f[R.PITS_ROW, i] = r
    return jnp.asarray(f)


def test_pit_distance_is_the_distance_to_the_nearest_active_rim():
    f = _pits((0.0, 0.0, 1.0, 0.6, 1.0, 1.0), (6.0, 0.0, 1.5, 0.6, 1.0, 1.0), (2.5, 0.0, 1.0, 0.6, 1.0, 0.0))
    assert float(R.pit_distance(f, jnp.array([3.0, 0.0]))) == pytest.approx(1.5)  # the inactive pit at 2.5 is no pit
    assert float(R.pit_distance(f, jnp.array([0.0, 2.5]))) == pytest.approx(1.5)
    assert float(R.pit_distance(f, jnp.array([6.2, 0.3]))) == 0.0  # inside
    # an ellipse of semi-axes 2 (x) and 0.5 (y): exact along its minor axis, a lower bound along its major one
    e = _pits((0.0, 0.0, 1.0, 0.6, 2.0, 1.0))
    assert float(R.pit_distance(e, jnp.array([0.0, 1.5]))) == pytest.approx(1.0)
    assert 0.0 < float(R.pit_distance(e, jnp.array([3.0, 0.0]))) <= 1.0
    assert float(R.pit_distance(_pits(), jnp.array([0.0, 0.0]))) >= 1e3  # no pits: out of reach


def test_pit_shaping_is_off_by_default_and_booked_under_obs():
    args = (jnp.float32(3.0), jnp.float32(3.0), jnp.float32(9.0), jnp.float32(0.0), jnp.float32(0.0))
    paper = R.RewardConfig(terms=R.PRESETS["R"])
    terms, total = R.reward_terms(paper, *args)
    assert R.add_pit_shaping(paper, terms, total, jnp.float32(0.5)) == (terms, total)  # eqs. 6-16 only
    shaped = R.RewardConfig(terms=R.PRESETS["R"], r_pit=2.0, pit_far=3.0)
    t2, total2 = R.add_pit_shaping(shaped, terms, total, jnp.float32(1.0))
    assert float(t2["obs"]) == pytest.approx(float(terms["obs"]) - 2.0 * np.exp(2.0) / 3.0)
    assert float(total2) == pytest.approx(float(total) - 2.0 * np.exp(2.0) / 3.0)
    assert float(R.add_pit_shaping(shaped, terms, total, jnp.float32(3.0))[1]) == float(total)  # beyond pit_far
    no_obs = R.RewardConfig(terms=R.PRESETS["R3"], r_pit=2.0)  # only where the obs term is on
    terms3, tot3 = R.reward_terms(no_obs, *args)
    assert float(R.add_pit_shaping(no_obs, terms3, tot3, jnp.float32(0.0))[1]) == float(tot3)



def test_env_adds_the_pit_shaping_to_its_obs_term(rugged_env):
    """A step 1 m from a pit's rim: the obs term is eq. 11 of the step's d_obs plus the shaping
    of the step's pit distance (one compile of a pose-only env)."""
    from terranav_jax.env import EnvConfig
    from terranav_jax.env.world import height_at

    cfg = R.RewardConfig(r_pit=1.0, pit_far=3.0)
    env = make_env("rugged_obstacle", config=dataclasses.replace(rugged_env.config, reward=cfg))
    state = env.reset(jax.random.PRNGKey(0))
    world = state.info["world"]
    pits = np.asarray(world.features[R.PITS_ROW])
    x, y, radius = pits[np.argmax(pits[:, 5])][:3]
    assert pits[:, 5].max() > 0.5, "rugged_obstacle's world 0 has a pit"
    px, py = x + radius + 1.2, y  # facing +x, away from the pit
    qpos = state.data.qpos.at[:3].set(jnp.array([px, py, float(height_at(world.hf, px, py)) + 0.26]))
    qpos = qpos.at[3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
    state = state.replace(data=state.data.replace(qpos=qpos))
    new = jax.jit(env.transition)(state, jnp.array([0.5, 0.0], jnp.float32))
    d_pit = R.pit_distance(world.features, new.data.qpos[:2])
    assert 0.5 < float(d_pit) < 3.0
    expected = R.r_obs(new.metrics["d_obs"]) - np.exp(3.0 - float(d_pit)) / 3.0
    assert float(new.metrics["r_obs"]) == pytest.approx(float(expected), rel=1e-5)
    assert EnvConfig().reward.r_pit == 0.0  # off by default


# ---------------------------------------------------------------- terminations
def test_goal_reached_terminates_with_success(flat_env, flat_step):
    state = flat_env.reset(jax.random.PRNGKey(5))
    world = state.info["world"]
    # Teleport next to the goal, facing it.
    goal = world.goal
    qpos = state.data.qpos.at[:2].set(goal - jnp.array([0.5, 0.0]))
    qpos = qpos.at[3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
    state = state.replace(data=state.data.replace(qpos=qpos))
    state = flat_step(state, jnp.array([0.5, 0.0]))
    assert bool(state.done) and bool(state.metrics["success"])
    assert float(state.reward) >= float(flat_env.config.reward.r_goal)


def test_goal_range_caps_the_observed_distance_only(flat_env):
    capped = make_env("flat_open", config=dataclasses.replace(flat_env.config, goal_range=5.0))
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    plain = jax.jit(jax.vmap(flat_env.reset))(keys)
    near = jax.jit(jax.vmap(capped.reset))(keys)
    dist = np.asarray(plain.metrics["distance_to_goal"])
    assert (dist > 5.0).all()  # flat_open's goals lie 15-25 m away
    np.testing.assert_allclose(np.asarray(plain.obs["pose"][:, -1, 0]), dist, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(near.obs["pose"][:, :, 0]), 5.0)  # every frame of the stack
    np.testing.assert_array_equal(np.asarray(near.metrics["distance_to_goal"]), dist)  # the true distance
    np.testing.assert_array_equal(np.asarray(near.obs["pose"][:, :, 1:]), np.asarray(plain.obs["pose"][:, :, 1:]))


def test_equal_envs_trace_reset_and_transition_once(flat_env, monkeypatch):
    """Envs of equal scenario and config are equal (and hash alike), and `reset` / `transition`
    are traced once for all of them, whatever program or batch they appear in; another config
    is another env, traced again. (goal_range 7.25: a config no other test traces.)"""
    from terranav_jax.env.ugv_env import UGVEnv

    config = dataclasses.replace(flat_env.config, goal_range=7.25)
    a, b = make_env("flat_open", config=config), make_env("flat_open", config=config)
    assert a is not b and a == b and hash(a) == hash(b) and a != flat_env
    traces = {"reset": 0, "transition": 0}

    def counted(name):
        body = getattr(UGVEnv, f"_{name}")

        def wrapper(self, *args):
            traces[name] += 1
            return body(self, *args)
        return wrapper

    for name in traces:
        monkeypatch.setattr(UGVEnv, f"_{name}", counted(name))
    keys = jax.random.split(jax.random.PRNGKey(0), N)
    state = jax.eval_shape(a.reset, keys[0])
    jax.eval_shape(jax.vmap(b.reset), keys)
    jax.eval_shape(jax.vmap(b.step), jax.eval_shape(jax.vmap(a.reset), keys), jnp.zeros((N,), jnp.int32))
    jax.eval_shape(a.transition, state, jnp.zeros((), jnp.int32))
    assert traces == {"reset": 1, "transition": 1}
    other = make_env("flat_open", config=dataclasses.replace(config, goal_range=7.5))
    jax.eval_shape(other.reset, keys[0])
    assert traces["reset"] == 2


def test_scenes_without_relief_render_by_the_plane_with_the_same_observations(monkeypatch):
    """flat_open / flat_obstacle have no relief, so their cameras use the exact plane caster;
    rugged scenes keep the height-field caster. On flat_obstacle (depth camera, pillars ahead)
    the plane env observes what the height-field env observes, state for state."""
    from terranav_jax.env import scenario as scenario_mod
    from terranav_jax.env import ugv_env
    from terranav_jax.env.distribution import distribution
    from terranav_jax.env.sensors import SensorConfig

    flat = [scenario_mod.load_scenario(n) for n in ("flat_open", "flat_obstacle")]
    rough = [scenario_mod.load_scenario(n) for n in ("rugged_open", "test_c_pit")]
    assert all(map(scenario_mod.has_flat_terrain, flat)) and not any(map(scenario_mod.has_flat_terrain, rough))
    mixed = distribution("mix", "", [(1.0, flat[1], flat[1]), (1.0, rough[0], rough[0])])
    assert not scenario_mod.has_flat_terrain(mixed)  # one member with relief is enough

    config = ugv_env.EnvConfig(sensors=SensorConfig.make(("depth",)))
    plane_env = make_env("flat_obstacle", config=config)
    assert plane_env.sensors.depth.method == plane_env.sensors.collision.method == "plane"
    assert make_env("rugged_open", config=config).sensors.depth.method == "columns"
    monkeypatch.setattr(ugv_env, "has_flat_terrain", lambda sc: False)
    field_env = make_env("flat_obstacle", config=config)
    assert field_env.sensors.depth.method == "columns"

    # Physics does not depend on the caster, so one episode of the plane env (one compiled MJX
    # step) gives the states, and both envs sense each of them as reset and step do (`_frame`).
    reset, step = jax.jit(jax.vmap(plane_env.reset)), jax.jit(jax.vmap(plane_env.step))
    states = [reset(jax.random.split(jax.random.PRNGKey(4), N))]
    for _ in range(10):
        states.append(step(states[-1], jnp.full((N,), plane_env.num_actions // 2, jnp.int32)))

    def sense(env):
        frame = jax.jit(jax.vmap(lambda s: env._frame(s.data, s.info["world"], s.info["key"])))
        frames = [frame(s) for s in states]
        return (np.stack([np.asarray(f["stack"]["depth"], np.float32) for f in frames]),
                np.stack([np.asarray(f["d_obs"]) for f in frames]))

    (a, d_a), (b, d_b) = sense(plane_env), sense(field_env)
    # observed: the same rays from the same state in two compiled programs (float32 rounding)
    np.testing.assert_allclose(a[-1], np.asarray(states[-1].obs["depth"][:, -1], np.float32), atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(d_a[-1], np.asarray(states[-1].metrics["d_obs"]), atol=1e-4)
    assert (np.abs(a - b) <= 2e-2).mean() >= 0.999  # float16 frames; grazing pixels at max range aside
    np.testing.assert_allclose(d_a, d_b, atol=2e-3)
    assert (a < 5.0).any()  # the images see obstacles and ground, not only sky


def test_overturn_collision_blowup_and_timeout_terminate(flat_env, flat_step):
    state = flat_env.reset(jax.random.PRNGKey(6))
    # Overturn: lay the chassis on its side (roll 90 degrees).
    q = jnp.array([np.cos(np.deg2rad(45)), np.sin(np.deg2rad(45)), 0.0, 0.0])
    tilted = state.replace(data=state.data.replace(qpos=state.data.qpos.at[3:7].set(q)))
    out = flat_step(tilted, jnp.array([0.0, 0.0]))
    assert bool(out.done) and bool(out.metrics["overturn"])
    # Blow-up: a NaN velocity ends the episode with a flag and never reaches the reward.
    broken = state.replace(data=state.data.replace(qvel=state.data.qvel.at[0].set(jnp.nan)))
    out = flat_step(broken, jnp.array([0.5, 0.0]))
    assert bool(out.done) and bool(out.metrics["blowup"]) and np.isfinite(float(out.reward))
    assert bool(jnp.all(jnp.isfinite(out.data.qpos)))
    # Timeout at max_steps.
    late = state.replace(info={**state.info, "step": jnp.int32(flat_env.scenario.max_steps - 1)})
    out = flat_step(late, jnp.array([0.0, 0.0]))
    assert bool(out.done) and bool(out.metrics["timeout"])


def test_a_longer_control_period_holds_the_action_and_keeps_the_time_limit():
    """control_dt 0.3 s: one step is 15 physics steps (0.3 s of simulated time) and drives as
    far as three 0.1 s steps of the same command; the scenario's max_steps (0.1 s steps) ends
    the episode after the same time, ceil(12 / 3) = 4 steps."""
    from terranav_jax.env import EnvConfig
    from terranav_jax.env.ugv_env import control_steps

    assert control_steps(400, 0.1) == 400 and control_steps(400, 0.3) == 134 and control_steps(50, 0.2) == 25
    assert int(control_steps(jnp.int32(400), 0.3)) == 134
    slow = make_env("flat_open", {"max_steps": 12}, EnvConfig(control_dt=0.3))
    fast = make_env("flat_open", {"max_steps": 12}, EnvConfig())
    assert slow.config.substeps == 15 and fast.config.substeps == 5
    cmd = jnp.asarray((1.0, 0.3), jnp.float32)
    run = lambda env, n: jax.jit(lambda s: jax.lax.scan(  # noqa: E731
        lambda s, _: (env.transition(s, cmd), (s.data.time, s.done)), s, None, length=n))
    s_slow, (t_slow, done_slow) = run(slow, 4)(slow.reset(jax.random.PRNGKey(3)))
    s_fast, _ = run(fast, 12)(fast.reset(jax.random.PRNGKey(3)))
    np.testing.assert_allclose(np.asarray(t_slow), [0.0, 0.3, 0.6, 0.9], atol=1e-6)
    assert not np.asarray(done_slow).any() and bool(s_slow.done) and bool(s_slow.metrics["timeout"])
    # the same command for the same 1.2 s: the same place within a few centimetres
    gap = float(jnp.linalg.norm(s_slow.data.qpos[:3] - s_fast.data.qpos[:3]))
    assert float(jnp.linalg.norm(s_fast.data.qpos[:2] - fast.reset(jax.random.PRNGKey(3)).data.qpos[:2])) > 0.5
    assert gap < 0.05, gap


def test_a_solid_ahead_ends_the_episode_as_a_collision(flat_env):
    """A pillar 0.5 m ahead of the nose: d_obs < 0.8 m, a collision, r_col. (On flat_obstacle:
    flat_open has no solids, so its env senses no obstacle slots.)"""
    assert not flat_env.solids
    env = make_env("flat_obstacle")
    assert env.solids
    state = env.reset(jax.random.PRNGKey(6))
    obst = state.info["world"].obstacles
    pos = state.data.qpos[:3]
    yaw = state.info["world"].start[2]
    ahead = pos[:2] + 1.2 * jnp.array([jnp.cos(yaw), jnp.sin(yaw)])
    obst = obst.replace(pos=obst.pos.at[0].set(jnp.array([ahead[0], ahead[1], pos[2]])),
                        active=obst.active.at[0].set(True), size=obst.size.at[0].set(jnp.array([0.2, 0.2, 1.0])))
    world = state.info["world"].replace(obstacles=obst)
    blocked = state.replace(info={**state.info, "world": world})
    out = jax.jit(env.transition)(blocked, jnp.array([0.0, 0.0]))
    assert bool(out.done) and bool(out.metrics["collision"])
    assert float(out.metrics["d_obs"]) < 0.8 and float(out.reward) <= -200.0 + 1e-3


def test_blowup_in_one_env_does_not_leak_into_others(rugged_vec):
    venv, step = rugged_vec
    vs = jax.jit(venv.reset)(jax.random.PRNGKey(7))
    state = vs.env
    qvel = state.data.qvel.at[1, 0].set(jnp.inf)
    vs = vs.replace(env=state.replace(data=state.data.replace(qvel=qvel)))
    out = step(vs, jnp.zeros((N,), jnp.int32)).env
    assert bool(out.metrics["blowup"][1]) and not bool(out.metrics["blowup"][jnp.array([0, 2, 3])].any())
    assert bool(jnp.all(jnp.isfinite(out.data.qpos))) and bool(jnp.all(jnp.isfinite(out.reward)))
    assert int(out.info["step"][1]) == 0  # reset


def test_finished_envs_take_episodes_from_the_pool(rugged_vec):
    """VecEnv starts episodes only when envs finish: from `init` (all pending) the pool fills the
    batch resets_per_step at a time; steps where nobody finishes start no episode; a finished env
    takes the next pooled episode (step 0, a new world) and the others are untouched."""
    venv, step = rugged_vec
    assert venv.resets_per_step == 1 and venv.pool_capacity == 2
    vs = jax.jit(venv.init)(jax.random.PRNGKey(11))
    assert bool(vs.env.info["pending"].all()) and int(vs.pool.count) == 0
    actions = jnp.zeros((N,), jnp.int32)
    valid = []
    for _ in range(N):
        vs = step(vs, actions)
        valid.append(np.asarray(vs.env.metrics["valid"]))
    assert not bool(vs.env.info["pending"].any())
    assert [int(v.sum()) for v in valid] == [0, 1, 2, 3]  # one more env running after each step
    refills, count = int(vs.pool.refills), int(vs.pool.count)
    assert refills == N and count == 0
    vs = step(vs, actions)  # nobody finishes (episodes are 400 steps): no episode is started
    assert not bool(vs.env.done.any())
    assert (int(vs.pool.refills), int(vs.pool.count)) == (refills, count)
    # env 2 times out on its next step and takes a fresh episode from the pool
    info = dict(vs.env.info)
    info["step"] = info["step"].at[2].set(int(rugged_vec[0].env.scenario.max_steps) - 1)
    before = vs.env.replace(info=info)
    vs = step(vs.replace(env=before), actions)
    assert bool(vs.env.done[2]) and bool(vs.env.metrics["timeout"][2])
    steps = np.asarray(vs.env.info["step"])
    assert steps[2] == 0 and (steps[[0, 1, 3]] == np.asarray(before.info["step"])[[0, 1, 3]] + 1).all()
    old_z, new_z = np.asarray(before.info["world"].hf.z[2]), np.asarray(vs.env.info["world"].hf.z[2])
    assert not np.array_equal(old_z, new_z)
    # the same key plays the same episodes
    again = jax.jit(venv.init)(jax.random.PRNGKey(11))
    for _ in range(N):
        again = step(again, actions)
    np.testing.assert_array_equal(np.asarray(again.env.info["world"].hf.z), np.asarray(before.info["world"].hf.z))


def test_write_world_yaws_and_resizes_boxes_for_mj_ray():
    """A long box yawed 90 degrees: mj_ray must see it rotated and at its full new length."""
    from terranav_jax.env.model import ModelSpec, load_model, write_world
    from terranav_jax.env.world import HeightField, Obstacles

    spec = ModelSpec()
    m = load_model(spec)
    k = spec.n_obstacles
    pos = np.zeros((k, 3))
    pos[:, 2] = -50.0
    size, yaw, active = np.full((k, 3), 0.3), np.zeros(k), np.zeros(k, bool)
    i = spec.n_cylinders  # first box slot
    pos[i], size[i], yaw[i], active[i] = (3.0, 0.0, 1.5), (2.0, 0.1, 0.5), np.pi / 2, True
    write_world(m, HeightField(z=np.ones((spec.nrow, spec.ncol), np.float32)),
                Obstacles(pos=pos, size=size, yaw=yaw, kind=spec.obstacle_kinds, active=active))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    geomid = np.zeros(1, np.int32)
    # Rotated, the box is 0.2 m thick along x and 4 m long along y: a ray at y = 1.5 hits x = 2.9.
    dist = mujoco.mj_ray(m, d, np.array([0.0, 1.5, 1.5]), np.array([1.0, 0.0, 0.0]), None, 1, -1, geomid)
    assert dist == pytest.approx(2.9, abs=1e-6)
