"""Evaluation episodes as a queue: a fixed number of env slots runs a list of episode keys.

    fn = make_rollout(env, q_fn, capacity=100, slots=32, keep=4, max_steps=400)
    records, qpos, worlds, loop_steps = fn(params, keys, lanes, n, scenario_params, policy_key,
                                           stop_stuck=False, need=0)

Episode i starts from `env.reset(keys[i], scenario_params with lane = lanes[i])` (lane -1: the
scenario draws it) and runs greedy steps (argmax of `q_fn(params, obs, key, actions)`, or of a
`q_fn` with a memory: see "Frame features" below) with
`env.transition` until its first `done` (the env's own rules: success, collision, overturn,
out of bounds, blow-up, or its scenario's max_steps). `slots` envs step together in one
jitted `lax.while_loop`; when an episode ends, its slot takes the next key (at most
`resets_per_step` slots per step start an episode, in a `lax.cond` that costs nothing when
none ends), so no slot steps a finished episode while others run, and the loop ends when
all `n` episodes have ended. Episode i's outcome depends only on its key (each env of a
vmapped batch steps on its own), so it is the same whichever slot runs it and whichever
episodes ran before it (`first`: a screen that is the start of a validation). Across slot
counts that holds in the tests (3 and 7 slots) and on rugged_open at 8, 12 and 16 slots, but
not bit for bit between far-apart counts: 34 and 100 slots ran the same 100 rugged_open
episodes in 22,126 and 22,104 steps (87 and 88 successes), as XLA may sum a batched op (a
matmul) in another order at another batch size and rough ground turns last bits into other
episodes. Every evaluation of a stage runs at one slot count (one compiled program).

One world per key: episodes start one reset at a time (`lax.map`, and a loop over the slots
that start), not as a vmapped batch. XLA vectorises a batched reset's arithmetic by the batch's
size, so a vmapped reset rounds a terrain's heights (and obstacle positions) differently in
their last bits by how many episodes start together, and on rough terrain that changes where
an episode goes (measured on rugged_obstacle: 14 of 40 episodes changed length when episodes
14-39 ran apart from 0-13). One at a time, a key's world is the same bits every time.

`n` is traced (at most `capacity`, the length of `keys`), so every evaluation of one env and
network (a stage's screens, validations and tests) shares ONE compiled program.

Decided early (`need`, traced; 0: never): the loop also ends as soon as fewer than `need` of
the `n` episodes can still succeed (n minus the failures so far), so a validation that can no
longer reach the best's successes, or a screen that can no longer pass, stops there. Its
records then hold the episodes that finished (`finished`); the others are zero. Which episodes
those are depends on `slots` (episodes end in the order the slots reach them).

Stuck (our addition, issue 21): an episode is *stuck* at a step when its distance to the goal
has not fallen by `stuck_progress` metres (default 0.5) within the last `stuck_window` steps
(default 50, 5 s at 1 m/s: a vehicle driving the goal's way gains 5 m in that time; steps of
0.1 s, `ugv_env.control_steps`, so the same 5 s at any control period). The
reference is the distance when the last such gain happened (the start distance at first). The
record `stuck` says whether the episode was stuck when it ended, so a timeout says whether the
vehicle was stuck or only slow. With `stop_stuck` (traced: the same program either way) a stuck
episode ends there, as a failure with none of the env's outcome flags.

Frame features: a `q_fn` with `init_memory(slots)` and `step(params, obs, step, memory) -> (q,
memory)` (`frame_features.FeatureQ`, the greedy policy of a QNetwork) carries its memory through
the loop, one entry per slot: the feature histories of its stacked modules, so that each frame
is encoded once, when observed, instead of four times in the frame stack. Each slot's
observation passes through `step` once per loop step with the env's `info["step"]` (0 restarts
the slot's history when it takes a new episode).

Records (per episode, arrays of `capacity`; entries >= n are zero): the outcome flags
(`FLAGS`), stuck, episode_return, episode_length (steps), travelled (m), speed_mean (m/s),
start_distance and final_distance (m to the goal), the per-term reward sums r_<term>_sum
(`REWARD_TERMS`), and finished. `qpos` (keep, max_steps + 1, nq): the trajectories of
episodes 0 .. keep-1, the final pose repeated after the episode's end; `worlds`: those
episodes' worlds.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from terranav_jax.env.rewards import TERMS
from terranav_jax.env.ugv_env import control_steps
from terranav_jax.metrics import OUTCOMES, STUCK_PROGRESS, STUCK_WINDOW
from terranav_jax import xla_options

FLAGS = OUTCOMES + ("strike",)  # the per-episode booleans of a record: how it ended, and a chassis strike
REWARD_TERMS = tuple(f"r_{t}" for t in TERMS)  # r_dis, r_target, r_obs, r_col, r_rp


def default_slots(capacity: int) -> int:
    """Env slots for a queue of `capacity` episodes: a third of them, at least 16 (or all)."""
    return int(min(capacity, max(16, -(-capacity // 3))))


def make_rollout(env, q_fn: Callable, capacity: int, slots: int | None = None, keep: int = 0,
                 max_steps: int | None = None, resets_per_step: int | None = None,
                 stuck_window: int = STUCK_WINDOW, stuck_progress: float = STUCK_PROGRESS):
    """The jitted queue rollout (module docstring). `max_steps` sizes the kept trajectories
    (default: the env scenario's); `resets_per_step` defaults to a quarter of the slots."""
    if stuck_window < 1 or not stuck_progress > 0:
        raise ValueError(f"stuck_window must be >= 1 and stuck_progress > 0, got {stuck_window}, {stuck_progress}")
    W, P = control_steps(int(stuck_window), env.config.control_dt), float(stuck_progress)  # 0.1 s steps
    E = int(capacity)
    S = int(min(E, slots or default_slots(E)))
    K = int(min(keep, E))
    T = int(max_steps if max_steps is not None else env.scenario.max_steps)
    R = int(max(1, min(S, resets_per_step or -(-S // 4))))
    with_memory = callable(getattr(q_fn, "step", None)) and callable(getattr(q_fn, "init_memory", None))

    def first_state(key, lane, sparams):
        return env.reset(key, sparams.replace(lane=lane))

    def start(keys, lanes, sparams):  # one reset at a time: see "One world per key" above
        return jax.lax.map(lambda kl: first_state(kl[0], kl[1], sparams), (keys, lanes))

    def run(params, keys, lanes, n, sparams, pkey, stop_stuck=False, need=0):
        n = jnp.minimum(jnp.asarray(n, jnp.int32), E)
        need = jnp.asarray(need, jnp.int32)
        stop_stuck = jnp.asarray(stop_stuck, bool)
        first = jnp.arange(S, dtype=jnp.int32)
        states = start(keys[:S], lanes[:S], sparams)
        ep = jnp.where(first < n, first, -1)  # the episode each slot runs (-1: none)
        zf, zb = jnp.zeros((E,), jnp.float32), jnp.zeros((E,), bool)
        rec = {**{k: zb for k in FLAGS}, "stuck": zb, "episode_return": zf, "episode_length": zf, "travelled": zf,
               "speed_sum": zf, "start_distance": zf, "final_distance": zf, "finished": zb,
               **{f"{t}_sum": zf for t in REWARD_TERMS}}
        slot_ep = jnp.where(ep >= 0, ep, E)
        rec["start_distance"] = rec["start_distance"].at[slot_ep].set(states.metrics["distance_to_goal"], mode="drop")
        acc = {k: jnp.zeros((S,), jnp.float32) for k in ("speed",) + REWARD_TERMS}
        traj = jnp.zeros((K, T + 1) + states.data.qpos.shape[1:], jnp.float32)
        world_like = jax.tree.map(lambda x: jnp.zeros((K,) + x.shape[1:], x.dtype), states.info["world"])
        kept = jnp.where((ep >= 0) & (ep < K), ep, K)
        traj = traj.at[kept, 0].set(states.data.qpos, mode="drop")
        worlds = jax.tree.map(lambda w, s: w.at[kept].set(s, mode="drop"), world_like, states.info["world"])
        # stuck rule: the distance at the last gain of P metres, and the steps since
        ref, since = states.metrics["distance_to_goal"], jnp.zeros((S,), jnp.int32)
        carry = dict(states=states, ep=ep, waiting=jnp.zeros((S,), bool), next_ep=jnp.minimum(n, S), rec=rec,
                     ref=ref, since=since, acc=acc, traj=traj, worlds=worlds, done_count=jnp.zeros((), jnp.int32),
                     failed=jnp.zeros((), jnp.int32), t=jnp.zeros((), jnp.int32), key=pkey,
                     memory=q_fn.init_memory(S) if with_memory else ())
        # every episode ends within its max_steps; slots waiting for a reset slot add a few steps
        limit = (E // S + 2) * (T + 1) + E

        def cond(c):  # episodes left, and still `need` successes possible
            return (c["done_count"] < n) & (c["t"] < limit) & (n - c["failed"] >= need)

        def body(c):
            states, ep = c["states"], c["ep"]
            key, k_act = jax.random.split(c["key"])
            memory = c["memory"]
            if with_memory:
                q, memory = q_fn.step(params, states.obs, states.info["step"], memory)
            else:
                q = q_fn(params, states.obs, k_act, env.actions)
            action = jnp.argmax(q, axis=-1).astype(jnp.int32)
            new = jax.vmap(env.transition)(states, action)
            m = new.metrics
            live = ep >= 0
            gained = m["distance_to_goal"] < c["ref"] - P
            ref = jnp.where(gained, m["distance_to_goal"], c["ref"])
            since = jnp.where(gained, 0, c["since"] + 1)
            stuck = since >= W
            ends = live & (new.done | (stop_stuck & stuck))
            acc = {"speed": c["acc"]["speed"] + m["speed"], **{t: c["acc"][t] + m[t] for t in REWARD_TERMS}}
            # the finished episodes' records
            at = jnp.where(ends, ep, E)
            r = dict(c["rec"])
            for k in FLAGS:
                r[k] = r[k].at[at].set(m[k] & new.done, mode="drop")
            r["stuck"] = r["stuck"].at[at].set(stuck, mode="drop")
            for k in ("episode_return", "episode_length", "travelled"):
                r[k] = r[k].at[at].set(m[k], mode="drop")
            r["final_distance"] = r["final_distance"].at[at].set(m["distance_to_goal"], mode="drop")
            r["speed_sum"] = r["speed_sum"].at[at].set(acc["speed"], mode="drop")
            for t in REWARD_TERMS:
                r[f"{t}_sum"] = r[f"{t}_sum"].at[at].set(acc[t], mode="drop")
            r["finished"] = r["finished"].at[at].set(True, mode="drop")
            kept = jnp.where(live & (ep < K), ep, K)
            traj = c["traj"].at[kept, jnp.minimum(new.info["step"], T)].set(new.data.qpos, mode="drop")
            # slots whose episode ended take the next keys
            need = ends | c["waiting"]
            rank = jnp.cumsum(need) - 1
            free = n - c["next_ep"]
            take = need & (rank < jnp.minimum(free, R))
            n_take = jnp.sum(take, dtype=jnp.int32)
            new_ep = c["next_ep"] + rank

            def start_episodes(args):
                idx = jnp.nonzero(take, size=R, fill_value=S)[0]  # the n_take slots that start, first
                eps = new_ep[jnp.minimum(idx, S - 1)]

                def start_one(i, a):  # one reset at a time, as `start`
                    states, r, traj, worlds, ref, since = a
                    slot, e = idx[i], eps[i]
                    fresh = first_state(keys[e], lanes[e], sparams)
                    states = jax.tree.map(lambda s, f: s.at[slot].set(f), states, fresh)
                    r = dict(r)
                    r["start_distance"] = r["start_distance"].at[e].set(fresh.metrics["distance_to_goal"])
                    if K:  # the kept episodes' first pose and world
                        k_at = jnp.where(e < K, e, K)
                        traj = traj.at[k_at, 0].set(fresh.data.qpos, mode="drop")
                        worlds = jax.tree.map(lambda w, f: w.at[k_at].set(f, mode="drop"), worlds, fresh.info["world"])
                    ref = ref.at[slot].set(fresh.metrics["distance_to_goal"])
                    since = since.at[slot].set(0)
                    return states, r, traj, worlds, ref, since

                return jax.lax.fori_loop(0, n_take, start_one, args)

            states, r, traj, worlds, ref, since = jax.lax.cond(n_take > 0, start_episodes, lambda a: a,
                                                               (new, r, traj, c["worlds"], ref, since))
            acc = {k: jnp.where(take | ends, 0.0, v) for k, v in acc.items()}
            ep = jnp.where(take, new_ep, jnp.where(ends, -1, ep))
            left = free - n_take  # episodes not started yet
            return dict(states=states, ep=ep, waiting=need & ~take & (left > 0), next_ep=c["next_ep"] + n_take, rec=r,
                        ref=ref, since=since, acc=acc, traj=traj, worlds=worlds, done_count=c["done_count"] + jnp.sum(ends, dtype=jnp.int32),
                        failed=c["failed"] + jnp.sum(ends & ~(m["success"] & new.done), dtype=jnp.int32),
                        t=c["t"] + 1, key=key, memory=memory)

        out = jax.lax.while_loop(cond, body, carry)
        rec = dict(out["rec"])
        rec["speed_mean"] = rec.pop("speed_sum") / jnp.maximum(rec["episode_length"], 1.0)
        # after its end, a kept trajectory repeats its final pose
        length = rec["episode_length"][:K].astype(jnp.int32) if K else jnp.zeros((0,), jnp.int32)
        steps = jnp.arange(T + 1)
        last = jnp.take_along_axis(out["traj"], jnp.minimum(length, T)[:, None, None], axis=1)
        traj = jnp.where((steps[None, :] > length[:, None])[:, :, None], last, out["traj"])
        return rec, traj, out["worlds"], out["t"]

    return xla_options.jit(run)
