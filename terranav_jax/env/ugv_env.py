"""The rough-terrain UGV environment: MJX physics, in-graph terrain, paper rewards.

Playground-style: a small env object holding static configuration and the MJX model, and a
frozen `State(data, obs, reward, done, metrics, info)` pytree. `reset(key)` and
`step(state, action)` act on ONE env; batch them with `jax.vmap` (see `make_env` docstring).

Per-env terrain: each env carries its own height field in `state.info["world"]`; the MJX
model's `hfield_data` is replaced by it inside `step`, so under `vmap` the physics sees a
batched height field at no extra cost.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from terranav_jax.env import contact
from terranav_jax.env import model as vehicle
from terranav_jax.env.rewards import RewardConfig, add_overturn_penalty, add_pit_shaping, pit_distance, reward_terms
from terranav_jax.env.distribution import ScenarioSpace, nominal_params, sample_params, to_space
from terranav_jax.env.scenario import Scenario, ScenarioParams, has_flat_terrain, has_solids, solid_slots, to_params
from terranav_jax.env.sensors.collision import reading_range
from terranav_jax.env.terrain import World, generate
from terranav_jax.env.world import height_at

REFERENCE_DT = 0.1  # s: the control period that step counts in scenarios (max_steps) and evaluation (stuck) mean
HISTORY = 10  # frames kept so that t-9, t-6, t-3, t can be read (eq. 5)
FRAME_LAGS = (9, 6, 3, 0)  # earliest first, newest last
CHASSIS_BOTTOM = -vehicle.CHASSIS_HALF[2]
SCENE_STREAM = 0x5CE4E  # fold_in data of the key that draws an episode's scene from a distribution


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """(v, w) command -> wheel velocity targets, with yaw-rate and speed loops.

    Skid steering with Coulomb friction turns far less than the kinematic model says (the
    wheels must scrub sideways) and loses speed while turning, so, like a real UGV's base
    controller, both are closed-loop (PI on the measured body-frame rates):
    w_eff = ff * w + kp * e_w + ki * int(e_w) and v_eff = v + v_kp * e_v + v_ki * int(e_v).
    Gains were tuned on flat ground with native MuJoCo (see README: vehicle).
    """

    ff: float = 2.0
    kp: float = 2.0
    ki: float = 4.0
    v_kp: float = 1.0
    v_ki: float = 2.0
    integral_limit: float = 1.0


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    model: vehicle.ModelSpec = vehicle.ModelSpec()
    control_dt: float = 0.1
    reward: RewardConfig = RewardConfig()
    drive: DriveConfig = DriveConfig()
    actions: tuple[tuple[float, float], ...] | None = None  # None: the lattice action set
    lattice_reading: str = "fastest_first"  # which reading of Algorithm 1 (terranav_jax.actions)
    auto_reset: bool = True
    terminate_on_strike: bool = True  # chassis touching the ground counts as a collision
    # The pose observation's goal distance d reads min(d, goal_range) (0: unlimited, the paper's
    # raw d). A policy then steers by the bearing alone while the goal is beyond the range, as it
    # learnt to in training, however far the goal is (rewards and metrics use the true distance).
    goal_range: float = 0.0
    # Wheel-terrain contact in MJX (env/contact.py): "mjx2" (MJX's own collider cut to the first
    # two of its four contacts per wheel: its contacts whenever no more than two touch, ~99 % of
    # wheel-steps; the constraint solve over half the rows), "mjx" (MJX's own, 4 per wheel) or
    # "closest" (one exact closest-point contact per wheel: faster still; stage 3 learnt worse)
    wheel_contact: str = "mjx2"
    # A terranav_jax.env.sensors.SensorConfig (e.g. SensorConfig.make(("depth", "points"))),
    # or None for pose only: only the enabled modalities are computed and observed (and d_obs, by
    # the collision camera, whatever the modalities: sensors/collision.py).
    sensors: Any = None

    @property
    def substeps(self) -> int:
        n = round(self.control_dt / self.model.timestep)
        if n < 1 or abs(n * self.model.timestep - self.control_dt) > 1e-9:
            raise ValueError(
                f"control_dt {self.control_dt} must be a multiple of model.timestep {self.model.timestep}"
            )
        return n


@struct.dataclass
class State:
    data: mjx.Data
    obs: dict
    reward: jnp.ndarray
    done: jnp.ndarray
    metrics: dict
    info: dict


# ---------------------------------------------------------------- small pure helpers
def control_steps(reference_steps, control_dt: float):
    """Control steps of `control_dt` that last as long as `reference_steps` steps of REFERENCE_DT
    (rounded up): a scenario's max_steps and the stuck window are times counted in 0.1 s steps,
    the same time whatever period a stage acts at. The identity at 0.1 s."""
    if abs(control_dt - REFERENCE_DT) < 1e-12:
        return reference_steps
    ratio = REFERENCE_DT / control_dt
    if isinstance(reference_steps, (int, np.integer)):
        return int(math.ceil(reference_steps * ratio - 1e-9))
    return jnp.ceil(jnp.asarray(reference_steps, jnp.float32) * ratio - 1e-6).astype(jnp.int32)


def quat_to_rpy(q):
    """MuJoCo (w, x, y, z) quaternion -> roll, pitch, yaw (rad)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_to_mat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def wrap_angle(a):
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def wheel_targets(cmd, speed, yaw_rate, integral, drive: DriveConfig, dt):
    """Wheel angular velocity targets (fl, rl, fr, rr) and the new (v, w) error integrals."""
    v, w = cmd[0], cmd[1]
    err = jnp.stack([v - speed, w - yaw_rate])
    integral = jnp.clip(integral + err * dt, -drive.integral_limit, drive.integral_limit)
    w_eff = drive.ff * w + drive.kp * err[1] + drive.ki * integral[1]
    v_eff = v + drive.v_kp * err[0] + drive.v_ki * integral[0]
    half = 0.5 * vehicle.TRACK_WIDTH
    left, right = v_eff - w_eff * half, v_eff + w_eff * half
    return jnp.array([left, left, right, right]) / vehicle.WHEEL_RADIUS, integral


def body_rates(qpos, qvel):
    """Forward speed (body x) and yaw rate (body z) of the free-floating chassis."""
    return (quat_to_mat(qpos[3:7]).T @ qvel[:3])[0], qvel[5]


class UGVEnv:
    """One rough-terrain navigation env. `reset`/`step` are pure; vmap them for a batch."""

    def __init__(self, scenario: Scenario, config: EnvConfig = EnvConfig()):
        self.scenario = scenario
        self.config = config
        # A plain scenario's numbers as arrays, or a distribution's (env/distribution.py), from
        # which reset draws each episode's ScenarioParams. A plain scenario keeps its
        # ScenarioParams as they are, so its programs (and their float rounding) do not change.
        self.params: ScenarioParams | ScenarioSpace = to_space(scenario) if scenario.variants else to_params(scenario)
        self.mj_model = vehicle.load_model(config.model)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
        with contact.wheel_contact(config.wheel_contact):  # sizes the contacts (env/contact.py)
            self._data0 = mjx.put_data(self.mj_model, mujoco.MjData(self.mj_model), impl="jax")
        self._chassis_body = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        if config.actions is None:
            from terranav_jax.actions import LatticeConfig, lattice_actions

            actions = lattice_actions(LatticeConfig(reading=config.lattice_reading))
        else:
            actions = np.asarray(config.actions, np.float32)
        self.actions = jnp.asarray(actions, jnp.float32)
        self._n_sub = config.substeps
        from terranav_jax.env import sensors

        # every env senses: at least d_obs through the collision camera (sensors/collision.py),
        # cast only as far as the reward and termination read it; on a scenario without relief
        # its cameras cast rays at the plane (exact there, and much cheaper than the height-field
        # walk). `sensors` is what the env really renders.
        sensed = config.sensors
        if sensed is None:
            sensed = sensors.SensorConfig.make((), obstacle_kinds=config.model.obstacle_kinds)
        sensed = sensed.with_collision_range(reading_range(config.reward))
        if has_flat_terrain(scenario):
            sensed = sensed.on_flat_terrain()
        self.sensors = sensed
        # the obstacle slots some episode can fill; the sensors look at those only (none: no solids)
        spec = config.model
        self.solid_slots = solid_slots(scenario, spec.n_cylinders, spec.n_boxes)
        self.solids = has_solids(scenario)
        self._sense = sensors.make_sense_fn(
            sensed, slots=None if len(self.solid_slots) == spec.n_obstacles else self.solid_slots)

    # ------------------------------------------------------------ sizes
    @property
    def num_actions(self) -> int:
        return int(self.actions.shape[0])

    @property
    def modalities(self) -> tuple[str, ...]:
        sensed = () if self.config.sensors is None else tuple(self.config.sensors.modalities)
        return ("pose",) + sensed

    # ------------------------------------------------------------ reset
    @property
    def nominal_params(self) -> ScenarioParams:
        """One episode's ScenarioParams of the scenario's first member (shapes, placeholders)."""
        return nominal_params(self.params) if isinstance(self.params, ScenarioSpace) else self.params

    # ------------------------------------------------------------ identity
    # Envs of equal scenario, config and sensors are the same env: `reset` and `transition` are
    # traced once per process for all of them (the jitted functions at the end of this file take
    # the env as a static argument), however many programs contain them (a trainer's init, chunk
    # and evaluations, eval_shape of any). Tracing an MJX step takes seconds. (The compiled
    # programs compute the same functions; their float rounding can differ from a program
    # traced without the inner calls, as it does with any change to a program.)
    def _identity(self):
        return type(self), self.scenario, self.config, self.sensors

    def __eq__(self, other):
        return isinstance(other, UGVEnv) and self._identity() == other._identity()

    def __hash__(self):
        return hash(self._identity())

    def reset(self, key, params: ScenarioSpace | ScenarioParams | None = None) -> State:
        """A fresh episode of `key`: exactly the scene of a ScenarioParams, or one drawn from a
        ScenarioSpace (default: the env's `params`, kept as constants of the program). Params of
        another scenario must keep its static traits: an env senses only the obstacle slots its
        scenario can fill (`solid_slots`; none when `solids` is False), and one without relief
        casts its cameras at the plane."""
        if params is None or params is self.params:
            return _reset_own(self, key)
        return _reset_with(self, key, params)

    def _reset(self, key, params) -> State:
        if isinstance(params, ScenarioSpace):  # a stream of its own: split(key) below stays the world's
            params = sample_params(jax.random.fold_in(key, SCENE_STREAM), params)
        k_world, k_next = jax.random.split(key)
        world = generate(k_world, params, self.config.model, self.scenario.roughness.scales)
        x, y, yaw = world.start[0], world.start[1], world.start[2]
        ground = height_at(world.hf, x, y)
        clearance = vehicle.WHEEL_RADIUS - (-0.08) + 0.03  # wheel bottom 3 cm above the ground
        qpos = self._data0.qpos
        qpos = qpos.at[:3].set(jnp.array([x, y, ground + clearance]))
        qpos = qpos.at[3:7].set(jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)]))
        data = self._data0.replace(qpos=qpos, qvel=jnp.zeros_like(self._data0.qvel))
        dist = jnp.linalg.norm(world.goal - world.start[:2])
        zero = jnp.zeros((), jnp.float32)
        info = {
            "world": world,
            "key": k_next,
            "step": jnp.zeros((), jnp.int32),
            "prev_dist": dist,
            "drive_integral": jnp.zeros((2,), jnp.float32),  # (speed, yaw-rate) PI integrals
            "travelled": zero,
            "return": zero,
            "params": params,
            "pending": jnp.zeros((), bool),  # VecEnv: finished, waiting for a reset slot
        }
        frame = self._frame(data, world, k_next)
        info["history"] = jax.tree.map(lambda a: jnp.repeat(a[None], HISTORY, axis=0), frame["stack"])
        obs = self._observe(info["history"], info["step"], frame)
        metrics = self._zero_metrics()
        metrics["distance_to_goal"] = dist
        return State(data=data, obs=obs, reward=zero, done=jnp.zeros((), bool), metrics=metrics, info=info)

    def _zero_metrics(self):
        z = jnp.zeros((), jnp.float32)
        f = jnp.zeros((), bool)
        return {
            "success": f, "overturn": f, "collision": f, "timeout": f, "out_of_bounds": f,
            "blowup": f, "strike": f, "episode_done": f, "valid": jnp.ones((), bool), "episode_return": z, "episode_length": z,
            "travelled": z, "speed": z, "distance_to_goal": z, "d_obs": z,
            "r_dis": z, "r_target": z, "r_obs": z, "r_col": z, "r_rp": z,
        }

    # ------------------------------------------------------------ observation
    def _frame(self, data, world: World, key):
        """Everything observed at one instant: the pose vector and any sensor images."""
        pos, quat = data.qpos[:3], data.qpos[3:7]
        roll, pitch, yaw = quat_to_rpy(quat)
        rot = quat_to_mat(quat)
        to_goal = world.goal - pos[:2]
        d = jnp.linalg.norm(to_goal)
        theta = wrap_angle(jnp.arctan2(to_goal[1], to_goal[0]) - yaw)
        v = (rot.T @ data.qvel[:3])[0]  # forward speed in the body frame
        w = data.qvel[5]  # free-joint angular velocity is in the body frame
        d_seen = d if self.config.goal_range <= 0 else jnp.minimum(d, self.config.goal_range)
        stack = {"pose": jnp.array([d_seen, theta, v, w], jnp.float32)}
        current = {}
        sensed = self._sense(world, pos, rot, key)
        d_obs = sensed.pop("d_obs")
        for k, val in sensed.items():
            (stack if k == "depth" else current)[k] = val
        return {"stack": stack, "current": current, "d_obs": d_obs, "roll": roll, "pitch": pitch,
                "yaw": yaw, "dist": d, "speed": v, "rot": rot, "pos": pos}

    def _observe(self, history, step, frame):
        idx = (step - jnp.array(FRAME_LAGS)) % HISTORY
        obs = {k: v[idx] for k, v in history.items()}
        obs.update(frame["current"])
        return obs

    # ------------------------------------------------------------ step
    def command(self, action):
        """An int action indexes the action set; a float (2,) action is (v, w) directly."""
        action = jnp.asarray(action)
        if jnp.issubdtype(action.dtype, jnp.integer):
            return self.actions[action]
        return jnp.clip(action.astype(jnp.float32), jnp.array([0.0, -1.0]), jnp.array([1.0, 1.0]))

    def physics(self, data, hfield_data, cmd, integral):
        """control_dt of physics: substeps of MJX with the yaw-rate loop, in a lax.scan."""
        model = self.mjx_model.replace(hfield_data=hfield_data)
        dt = self.config.model.timestep

        def substep(carry, _):
            d, integ = carry
            speed, yaw_rate = body_rates(d.qpos, d.qvel)
            ctrl, integ = wheel_targets(cmd, speed, yaw_rate, integ, self.config.drive, dt)
            with contact.wheel_contact(self.config.wheel_contact):  # while tracing the step
                d = mjx.step(model, d.replace(ctrl=ctrl))
            return (d, integ), None

        (data, integral), _ = jax.lax.scan(substep, (data, integral), None, length=self._n_sub)
        return data, integral

    def step(self, state: State, action) -> State:
        """One control period; with `config.auto_reset`, a done env comes back freshly reset
        (its reward, done and metrics are those of the finished step)."""
        new = self.transition(state, action)
        if self.config.auto_reset:
            fresh = self.reset(new.info["key"])
            fresh = fresh.replace(metrics=new.metrics, reward=new.reward, done=new.done)
            new = jax.tree.map(lambda a, b: jnp.where(new.done, a, b), fresh, new)
        return new

    def transition(self, state: State, action) -> State:
        """One control period without any reset."""
        return _transition(self, state, action)

    def _transition(self, state: State, action) -> State:
        info = state.info
        world: World = info["world"]
        cmd = self.command(action)
        hdata = (world.hf.z / world.hf.z_max).ravel()
        data, integ = self.physics(state.data, hdata, cmd, info["drive_integral"])
        blowup = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        # A blown-up env keeps its last good state for the observation; it is reset below.
        data = jax.tree.map(lambda new, old: jnp.where(blowup, old, new), data, state.data)
        key, k_sense = jax.random.split(info["key"])
        frame = self._frame(data, world, k_sense)
        step = info["step"] + 1
        history = jax.tree.map(lambda h, f: h.at[step % HISTORY].set(f), info["history"], frame["stack"])
        obs = self._observe(history, step, frame)

        rcfg = self.config.reward
        roll_deg, pitch_deg = jnp.rad2deg(frame["roll"]), jnp.rad2deg(frame["pitch"])
        terms, reward = reward_terms(rcfg, frame["dist"], info["prev_dist"], frame["d_obs"], roll_deg, pitch_deg)
        if rcfg.r_pit:  # 0 unless configured
            terms, reward = add_pit_shaping(rcfg, terms, reward, pit_distance(world.features, frame["pos"][:2]))
        reward = jnp.where(blowup, 0.0, reward).astype(jnp.float32)

        strike = self._chassis_strike(world, frame["pos"], frame["rot"])
        success = frame["dist"] < rcfg.goal_radius
        overturn = (jnp.abs(roll_deg) > rcfg.overturn_deg) | (jnp.abs(pitch_deg) > rcfg.overturn_deg)
        collision = frame["d_obs"] < rcfg.collision_distance
        if self.config.terminate_on_strike:
            collision = collision | strike
        spec = self.config.model
        margin = 0.5
        out = (jnp.abs(frame["pos"][0]) > spec.half_x - margin) | (jnp.abs(frame["pos"][1]) > spec.half_y - margin)
        timeout = step >= control_steps(info["params"].max_steps, self.config.control_dt)
        # One cause per episode, in this order of precedence.
        success = success & ~blowup
        overturn = overturn & ~success & ~blowup
        collision = collision & ~success & ~overturn & ~blowup
        out = out & ~success & ~overturn & ~collision & ~blowup
        done = blowup | success | overturn | collision | out | timeout
        terms, reward = add_overturn_penalty(rcfg, terms, reward, overturn)  # 0 unless configured
        timeout = timeout & ~(blowup | success | overturn | collision | out)

        moved = jnp.linalg.norm(data.qpos[:2] - state.data.qpos[:2])
        travelled = info["travelled"] + moved
        ep_return = info["return"] + reward
        metrics = {
            "success": success, "overturn": overturn, "collision": collision, "timeout": timeout,
            "out_of_bounds": out, "blowup": blowup, "strike": strike, "episode_done": done,
            "valid": jnp.ones((), bool),
            "episode_return": ep_return, "episode_length": step.astype(jnp.float32),
            "travelled": travelled, "speed": frame["speed"], "distance_to_goal": frame["dist"],
            "d_obs": frame["d_obs"], **{f"r_{k}": v.astype(jnp.float32) for k, v in terms.items()},
        }
        info = dict(info, key=key, step=step, prev_dist=frame["dist"], drive_integral=integ,
                    travelled=travelled, history=history)
        info["return"] = ep_return
        return State(data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    def _chassis_strike(self, world: World, pos, rot):
        """True when the terrain reaches the chassis underside (bellying, nose or tail strike)."""
        hx, hy = vehicle.CHASSIS_HALF[0], vehicle.CHASSIS_HALF[1]
        xs = jnp.array([-hx, 0.0, hx])
        ys = jnp.array([-hy, 0.0, hy])
        local = jnp.stack(jnp.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        local = jnp.concatenate([local, jnp.full((local.shape[0], 1), CHASSIS_BOTTOM)], axis=1)
        world_pts = pos + local @ rot.T
        ground = jax.vmap(lambda p: height_at(world.hf, p[0], p[1]))(world_pts)
        return jnp.any(ground > world_pts[:, 2])

    # ------------------------------------------------------------ native MuJoCo
    def to_mujoco(self, state: State):
        """One unbatched state -> native (MjModel, MjData) of the same world, after mj_forward."""
        world: World = jax.device_get(state.info["world"])
        if np.ndim(world.hf.z) != 2:
            raise ValueError("to_mujoco takes one unbatched state; index the batch first")
        m = vehicle.load_model(self.config.model)
        vehicle.write_world(m, world.hf, world.obstacles)
        goal_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "goal")
        gz = float(height_at(world.hf, world.goal[0], world.goal[1]))
        m.site_pos[goal_site] = (float(world.goal[0]), float(world.goal[1]), gz + 0.3)
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(state.data.qpos, np.float64)
        d.qvel[:] = np.asarray(state.data.qvel, np.float64)
        d.ctrl[:] = np.asarray(state.data.ctrl, np.float64)
        d.time = float(state.data.time)
        mujoco.mj_forward(m, d)
        return m, d

    def native_step(self, m, d, cmd, integral=(0.0, 0.0)) -> np.ndarray:
        """One control period of native mj_step with the same drive loops (the MJX oracle)."""
        dt = m.opt.timestep
        integral = np.asarray(integral, np.float64)
        for _ in range(self._n_sub):
            speed, yaw_rate = body_rates(d.qpos, d.qvel)
            ctrl, integral = wheel_targets(np.asarray(cmd), speed, yaw_rate, integral, self.config.drive, dt)
            d.ctrl[:] = np.asarray(ctrl, np.float64)
            mujoco.mj_step(m, d)
        return np.asarray(integral)


# The traced programs of UGVEnv (see "identity" above): static in the env, so one trace per equal env.
@functools.partial(jax.jit, static_argnums=0)
def _reset_own(env: UGVEnv, key) -> State:
    return env._reset(key, env.params)


@functools.partial(jax.jit, static_argnums=0)
def _reset_with(env: UGVEnv, key, params) -> State:
    return env._reset(key, params)


@functools.partial(jax.jit, static_argnums=0)
def _transition(env: UGVEnv, state: State, action) -> State:
    return env._transition(state, action)
