"""Where an evaluation step goes: the queue rollout's loop step against its parts.

    python benchmarks/eval_profile.py [--checkpoint models/curriculum-cpu] [--scene test_c_pit]
                                      [--slots 34] [--episodes 100]

Times (ms per loop step of the whole batch of `slots` envs, second call after the compile):

* the queue rollout (`terranav_jax.rollout`, the trainer's evaluation program) over
  `--episodes` episodes, and over `--slots` episodes (one wave: no slot takes a new episode);
* a jitted `lax.scan` of 50 greedy steps (Q network on the raw 4-frame stacks +
  `env.transition`) of fresh episodes, the work without the queue's bookkeeping;
* one greedy transition from the first frame of fresh episodes (standing wheels), the Q
  network alone (on the raw 4-frame stack, and on per-frame features: only the newest frame
  encoded, as the rollout runs it), and one episode start (`env.reset`) of 1, slots/4 and
  slots episodes.

So the gap between the rollout and the greedy scan is the queue's cost, and the gap between
the greedy scan and the standing transition is what driving (contacts, the solver) adds.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from terranav_jax.env.scenario import load_scenario
from terranav_jax.env.ugv_env import UGVEnv
from terranav_jax.frame_features import FeatureQ
from terranav_jax.nets import QNetwork
from terranav_jax.policies import checkpoint_policy, find_stage
from terranav_jax.train.evaluate import Evaluator
from terranav_jax.train.resolve import net_config
from terranav_jax import xla_options


def timed(fn, *args, repeat: int = 1):
    """Seconds of one call (mean of `repeat`) after a first, compiling call."""
    jax.block_until_ready(fn(*args))
    t = time.perf_counter()
    for _ in range(repeat):
        out = jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t) / repeat, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="models/curriculum-cpu")
    ap.add_argument("--scene", default="test_c_pit")
    ap.add_argument("--slots", type=int, default=34)
    ap.add_argument("--episodes", type=int, default=100)
    a = ap.parse_args()
    S = a.slots

    policy = checkpoint_policy(a.checkpoint)
    cfg, stage, _ = find_stage(a.checkpoint, None)
    env = UGVEnv(load_scenario(a.scene), policy.env_config)
    net = QNetwork(net_config(cfg, stage))
    params = policy.params

    fq = FeatureQ(net)

    def q(p, obs):
        return fq(p, obs)

    def greedy_step(state, p):
        action = jnp.argmax(q(p, state.obs), axis=-1).astype(jnp.int32)
        return jax.vmap(env.transition)(state, action)

    start = jax.jit(jax.vmap(lambda k: env.reset(k, env.params)))
    states = start(jax.random.split(jax.random.PRNGKey(0), S))
    print(f"{a.checkpoint} on {a.scene}, {S} slots; ms per loop step of the batch")

    ev = Evaluator(env, net, max(a.episodes, S), S)
    for n in (a.episodes, S):
        dt, out = timed(ev.jitted, *ev._args(params, jax.random.PRNGKey(0), n))
        records, _, _, loop_steps = out
        useful = float(records["episode_length"].sum())
        print(f"  rollout, {n} episodes: {dt:.2f} s, {int(loop_steps)} loop steps, "
              f"{dt / int(loop_steps) * 1e3:.1f} ms a step, {useful / dt:.0f} episode steps/s")

    scan = xla_options.jit(lambda s, p: jax.lax.scan(lambda s, _: (greedy_step(s, p), None), s, None, length=50)[0])
    dt, _ = timed(scan, states, params)
    print(f"  scan of 50 greedy steps:           {dt / 50 * 1e3:.1f}")
    dt, _ = timed(xla_options.jit(greedy_step), states, params, repeat=10)
    print(f"  greedy step from the first frame:  {dt * 1e3:.1f}")
    dt, _ = timed(xla_options.jit(q), params, states.obs, repeat=10)
    print(f"  Q network (4-frame stack):          {dt * 1e3:.1f}")
    memory = fq.init_memory(S)
    dt, _ = timed(xla_options.jit(fq.step), params, states.obs, states.info["step"], memory, repeat=10)
    print(f"  Q network (newest frame encoded):   {dt * 1e3:.1f}")
    for r in sorted({1, max(1, S // 4), S}):
        dt, _ = timed(start, jax.random.split(jax.random.PRNGKey(1), r), repeat=5)
        print(f"  env.reset x {r}:{' ' * (22 - len(str(r)))}{dt * 1e3:.1f}")


if __name__ == "__main__":
    main()
