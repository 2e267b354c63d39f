"""Where one MJX physics step goes, by part: N envs on rugged_obstacle (no sensors), a wheel
collider (`EnvConfig.wheel_contact`, the env's default mjx2); `iterations` overrides the Newton
solver's maximum iterations (a what-if).

    python benchmarks/physics_profile.py [N=256] [iterations=4] [mjx2|mjx|closest]

Each part is timed as a jitted `lax.scan` of 50 calls on a batch 20 physics steps after reset
(wheels driving, contacts active), best of three runs after the compile, in ms per physics step
for the whole batch, compiled as the env's programs are (`xla_options`): kinematics; + collision; fwd_position (+ com, inertia, factorisation,
constraint rows); + velocity, actuation and smooth acceleration; forward (+ the constraint
solver); step (+ integration). Uses MJX internals (mujoco.mjx._src), pinned with mujoco-mjx.
"""

import sys
import time

import jax
import jax.numpy as jnp
from mujoco import mjx
from mujoco.mjx._src import collision_driver, smooth
from mujoco.mjx._src import forward as F

from terranav_jax.env import EnvConfig, contact, make_env
from terranav_jax.env.vec import VecEnv
from terranav_jax import xla_options

STEPS = 50


def upto_acceleration(m, d):
    d = F.fwd_position(m, d)
    d = F.fwd_velocity(m, d)
    d = F.fwd_actuation(m, d)
    return F.fwd_acceleration(m, d)


PARTS = {
    "kinematics": smooth.kinematics,
    "+ collision": lambda m, d: collision_driver.collision(m, smooth.kinematics(m, d)),
    "fwd_position": F.fwd_position,
    "+ vel, act, acc": upto_acceleration,
    "forward (+ solver)": mjx.forward,
    "step (+ integrate)": mjx.step,
}


def main(n: int = 256, iterations: int = 4, wheel_contact: str = EnvConfig.wheel_contact) -> None:
    env = make_env("rugged_obstacle", config=EnvConfig(sensors=None, auto_reset=False, wheel_contact=wheel_contact))
    state = jax.jit(VecEnv(env, n).reset)(jax.random.PRNGKey(0)).env
    hdata = jax.vmap(lambda w: (w.hf.z / w.hf.z_max).ravel())(state.info["world"])
    model = env.mjx_model.replace(opt=env.mjx_model.opt.replace(iterations=iterations))

    def scan(fn, length):
        step = jax.vmap(lambda d, h: fn(model.replace(hfield_data=h), d))
        return xla_options.jit(lambda data: jax.lax.scan(lambda d, _: (step(d, hdata), None), data, None, length=length)[0])

    data = jax.vmap(lambda d: d.replace(ctrl=jnp.full_like(d.ctrl, 5.0)))(state.data)
    with contact.wheel_contact(wheel_contact):  # MJX reads its collider while tracing
        data = jax.block_until_ready(scan(mjx.step, 20)(data))
    print(f"N = {n}, solver iterations {iterations}, wheel_contact {wheel_contact}: ms per physics step of the batch")
    for name, fn in PARTS.items():
        run = scan(fn, STEPS)
        with contact.wheel_contact(wheel_contact):
            jax.block_until_ready(run(data))
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(run(data))
            best = min(best, time.perf_counter() - t0)
        print(f"  {name:20s} {1000 * best / STEPS:7.2f}", flush=True)


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]), *sys.argv[3:4])
