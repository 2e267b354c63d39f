"""Jitted, vmapped evaluation with the paper's metrics (IV-B-2) and test protocols (Tables V, VII).

    python -m terranav_jax.evaluate --checkpoint RUN --scenario NAME_OR_YAML --episodes N
        [--seed S] [--json out.json] [--protocol random|fixed_seed|centreline]
        [--stage NAME] [--policy greedy|random|straight] [--reward R1|R2|R3|R[+TERM...]]
        [--set key=value ...] [--trajectories K] [--video out.gif|out.mp4 [--video-episode I]]
        [--mirror]

``--checkpoint`` is a run folder (``runs/<name>-<timestamp>/``; its last stage with a
checkpoint, or ``--stage``) or one stage folder (``runs/<run>/<stage>``). Without a
checkpoint, ``--policy random`` (uniform over the lattice actions) or ``--policy straight``
(drive at the goal bearing: the action whose w is closest to ``clip(1.5 * theta, -1, 1)``,
theta the goal bearing in the vehicle frame) evaluate through the same pipeline. ``--mirror``
acts on Q averaged with the left-right mirrored world's (``terranav_jax.mirror``; our addition).

Evaluation: the project's one rollout (``terranav_jax.rollout``): the N episode keys run as a
queue over a fixed number of env slots (``env.reset`` / ``env.transition`` with
``auto_reset=False``) in one jitted ``lax.while_loop``; a slot whose episode ended takes the
next key, and each episode's outcome is latched at its first ``done``. The greedy policy is
argmax of Q. The compiled function takes the scenario's numbers as traced arguments
(``ScenarioParams``), so every scenario with the same roughness wavelengths, env config,
policy, N and step cap shares one compile (the report evaluates five test scenes with one
compile per network).

Protocols (Table V; the episode keys, hence worlds, starts and goals, follow from the seed):

``random``      N independent episodes, each with its own random world, start and goal
                (Table V, Pose: "100 tests with randomly selected initial positions").
                Without ``--seed`` the seed is drawn from the OS and reported, so a run
                can be repeated with ``--seed``.
``fixed_seed``  N independent episodes from a fixed seed (default 0): every network
                evaluated with the same seed and N meets exactly the same N episodes
                (Table V, Image: "100 tests with a fixed random seed to ensure
                consistency"). In this seeded simulator both protocols are reproducible;
                they differ in the seed default and the key stream.
``centreline``  the scenario with ``start_goal.mode: centreline``: starts on P parallel
                lanes across the centreline (P = ``start_goal.centreline_points``, 10 by
                default), each facing its goal straight ahead, all on ONE terrain: episode
                i drives lane ``i mod P`` of terrain ``i // P`` (fixed seed, default 0).
                ``--episodes 10`` is Table V's "10 initial points along the centreline".

Output: the metrics (``terranav_jax.metrics.episode_metrics``; JSON keys documented there
and in the README) on stdout and, with ``--json``, a JSON file with the metrics, the
metadata and every per-episode record, plus ``<same name>.npz`` with the worlds (height
field, obstacles, terrain features, start, goal) and the full qpos trajectories of the
first K episodes (the report's Fig. 8 and video).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from terranav_jax import metrics as M
from terranav_jax.compilation_cache import enable_compilation_cache
from terranav_jax.metrics import STUCK_PROGRESS, STUCK_WINDOW
from terranav_jax.policies import (  # noqa: F401  (re-exported: the evaluation API)
    POLICIES, REWARDS, EvalError, Policy, baseline_policy, checkpoint_policy, env_config_for,
    later_stages_without_checkpoint, variant_name, variant_of)

PROTOCOLS = ("random", "fixed_seed", "centreline")
KEEP_TRAJECTORIES = 4


# ---------------------------------------------------------------- the rollout
_COMPILED: dict = {}


def _compiled_rollout(env, policy: Policy, n: int, T: int, K: int, stuck: tuple[int, float]):
    """The project's queue rollout (terranav_jax.rollout) for this env, policy and sizes, cached."""
    from terranav_jax.rollout import make_rollout

    try:
        key = (env.config, env.sensors, tuple(env.scenario.roughness.scales), policy.cache_key, n, T, K, stuck)
        hash(key)
    except TypeError:
        key = (id(env), id(policy), n, T, K, stuck)
    fn = _COMPILED.get(key)
    if fn is None:
        fn = make_rollout(env, policy.apply, capacity=n, keep=K, max_steps=T, stuck_window=stuck[0],
                          stuck_progress=stuck[1])
        _COMPILED[key] = fn
    return fn


# ---------------------------------------------------------------- protocols
def protocol_keys(env, protocol: str, episodes: int, seed: int):
    """(N, 2) uint32 episode keys of a protocol, and the lane of each episode (or None)."""
    import jax

    base = jax.random.PRNGKey(seed)
    if protocol == "random":
        return jax.random.split(jax.random.fold_in(base, 1), episodes), None
    if protocol == "fixed_seed":
        return jax.random.split(base, episodes), None
    # centreline: episode i drives lane i mod P of terrain i // P (one reset key per terrain;
    # in centreline mode the terrain does not depend on the lane, see env.terrain)
    lanes = int(env.scenario.start_goal.centreline_points)
    terrains = jax.random.split(jax.random.fold_in(base, 3), -(-episodes // lanes))
    i = np.arange(episodes)
    return terrains[i // lanes], (i % lanes).tolist()


# ---------------------------------------------------------------- evaluation
@dataclasses.dataclass
class EvalResult:
    meta: dict
    metrics: dict
    records: dict  # field -> (N,) numpy
    qpos: np.ndarray  # (K, T + 1, nq) trajectories of the first K episodes
    worlds: dict  # numpy arrays of the first K episodes' worlds (see `world_arrays`)

    def trajectories_xy(self) -> list[list[list[float]]]:
        out = []
        for i in range(self.qpos.shape[0]):
            length = int(self.records["episode_length"][i])
            out.append(np.round(self.qpos[i, : length + 1, :2], 3).tolist())
        return out

    def to_json(self) -> dict:
        recs = {k: (v.astype(int) if v.dtype == bool or np.issubdtype(v.dtype, np.integer)
                    else np.round(v.astype(float), 5)).tolist() for k, v in self.records.items()}
        return {**self.meta, "metrics": self.metrics, "records": recs,
                "trajectories": {"episodes": list(range(self.qpos.shape[0])), "xy": self.trajectories_xy()}}

    def save(self, path) -> tuple[Path, Path]:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        npz = path.with_suffix(".npz")
        meta = dict(self.meta, npz=npz.name)
        self.meta = meta
        if npz == path:
            raise EvalError(f"{path}: the JSON file would overwrite its own .npz sidecar; use another name")
        np.savez_compressed(npz, qpos=self.qpos, episode_length=self.records["episode_length"], **self.worlds)
        from terranav_jax.train.files import write_text

        write_text(path, json.dumps(self.to_json(), indent=1))
        return path, npz


def world_arrays(world) -> dict[str, np.ndarray]:
    """A (batched) terrain.World as flat numpy arrays (the .npz sidecar's keys)."""
    import jax

    w = jax.device_get(world)
    return {
        "hf_z": np.asarray(w.hf.z, np.float32),
        "hf_half": np.asarray([w.hf.half_x, w.hf.half_y, w.hf.z_max], np.float32),
        "obstacle_pos": np.asarray(w.obstacles.pos), "obstacle_size": np.asarray(w.obstacles.size),
        "obstacle_yaw": np.asarray(w.obstacles.yaw), "obstacle_kind": np.asarray(w.obstacles.kind),
        "obstacle_active": np.asarray(w.obstacles.active), "features": np.asarray(w.features),
        "start": np.asarray(w.start), "goal": np.asarray(w.goal),
    }


def make_eval_env(scenario, policy: Policy, protocol: str = "random", overrides: dict | None = None):
    """The env of an evaluation (checked: scenario, overrides, observations)."""
    from terranav_jax.env import ScenarioError, make_env

    if protocol not in PROTOCOLS:
        raise EvalError(f"--protocol: unknown protocol {protocol!r}; choose from {list(PROTOCOLS)}")
    overrides = dict(overrides or {})
    if protocol == "centreline":
        overrides.setdefault("start_goal.mode", "centreline")
    try:
        env = make_env(str(scenario), overrides or None, policy.env_config)
    except ScenarioError as e:
        raise EvalError(f"--scenario: {e}") from None
    return env


def check_env(env, policy: Policy, params=None) -> None:
    """Observation keys and action count against the policy, by shape evaluation (no compile)."""
    import jax

    if policy.name == "greedy":
        obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
        missing = [k for k in policy.obs_keys if k not in obs]
        if missing:
            raise EvalError(f"the network reads {missing} but the env observes {sorted(obs)} "
                            f"(env sensors: {env.config.sensors})")
        n_act = (policy.net or {}).get("num_actions")
        if n_act is not None and int(n_act) != env.num_actions:
            raise EvalError(f"the network has {n_act} actions, the env {env.num_actions}")


def evaluate(scenario, policy: Policy, episodes: int, seed: int | None = None, protocol: str = "random",
             overrides: dict | None = None, keep: int = KEEP_TRAJECTORIES, max_steps: int | None = None,
             env=None, verbose: bool = False, stuck_window: int = STUCK_WINDOW,
             stuck_progress: float = STUCK_PROGRESS, stop_stuck: bool = False) -> EvalResult:
    """Runs `episodes` greedy (or baseline) episodes of `policy` on `scenario` (name or YAML).

    `max_steps` caps the compiled loop (default: the scenario's own max_steps); pass the
    largest max_steps of several scenarios to let them share one compile. The stuck rule
    (`stuck_window` steps without `stuck_progress` m of progress; `stop_stuck` ends such an
    episode as a failure) is terranav_jax.rollout's.
    """
    import jax

    if episodes < 1:
        raise EvalError(f"--episodes: must be >= 1, got {episodes}")
    if keep < 0:
        raise EvalError(f"--trajectories: must be >= 0, got {keep}")
    if stuck_window < 1:
        raise EvalError(f"--stuck-window: must be >= 1 step, got {stuck_window}")
    if not stuck_progress > 0:
        raise EvalError(f"--stuck-progress: must be > 0 m, got {stuck_progress}")
    seed_drawn = False
    if seed is None:
        if protocol == "random":
            seed = int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF
            seed_drawn = True
        else:
            seed = 0
    env = env if env is not None else make_eval_env(scenario, policy, protocol, overrides)
    if env.config.auto_reset:
        raise EvalError("evaluation needs an env with auto_reset=False")
    check_env(env, policy)
    sc = env.scenario
    T = int(max(max_steps or 0, sc.max_steps))
    K = int(min(keep, episodes))
    t0 = time.time()
    keys, lanes = protocol_keys(env, protocol, episodes, seed)
    fn = _compiled_rollout(env, policy, episodes, T, K, (int(stuck_window), float(stuck_progress)))
    pkey = jax.random.fold_in(jax.random.PRNGKey(seed), 7)
    lane_arg = np.full(episodes, -1, np.int32) if lanes is None else np.asarray(lanes, np.int32)
    rec, traj, world0, steps = jax.device_get(fn(policy.params, keys, lane_arg, episodes, env.params, pkey,
                                                 bool(stop_stuck)))
    wall = time.time() - t0
    records = {k: np.asarray(v) for k, v in rec.items()}
    if lanes is not None:
        records["lane"] = np.asarray(lanes, np.int32)
    metrics = M.episode_metrics(records, control_dt=env.config.control_dt)
    scenario_file = str(Path(scenario).resolve()) if Path(str(scenario)).suffix in (".yaml", ".yml") else None
    meta = {
        "scenario": sc.name, "scenario_file": scenario_file, "overrides": dict(overrides or {}),
        "protocol": protocol, "seed": int(seed), "seed_drawn": seed_drawn, "episodes": int(episodes),
        "policy": policy.name, "mirror": bool(policy.mirror), "variant": policy.variant,
        "checkpoint": policy.checkpoint, "stage": policy.stage,
        "run_name": policy.run_name, "train_scenario": policy.train_scenario,
        "modalities": list(policy.modalities), "reward_terms": list(env.config.reward.terms),
        "r_goal": float(env.config.reward.r_goal), "control_dt": float(env.config.control_dt),
        "max_steps": int(sc.max_steps), "stuck_window": int(stuck_window), "stuck_progress": float(stuck_progress),
        "stop_stuck": bool(stop_stuck), "loop_steps": int(steps), "all_finished": bool(records["finished"].all()),
        "wall_s": round(wall, 2),
    }
    if verbose:
        print(f"[evaluate] {episodes} episodes of {policy.variant} on {sc.name} ({protocol}, seed {seed}) "
              f"in {wall:.1f} s (compile included)", file=sys.stderr)
    return EvalResult(meta=meta, metrics=metrics, records=records, qpos=np.asarray(traj), worlds=world_arrays(world0))


# ---------------------------------------------------------------- CLI
def _parse_set(items: list[str]) -> dict:
    import yaml

    out = {}
    for text in items or []:
        if "=" not in text:
            raise EvalError(f"--set {text!r}: expected key=value (e.g. max_steps=50)")
        k, v = text.split("=", 1)
        try:
            out[k.strip()] = yaml.safe_load(v)
        except yaml.YAMLError as e:
            from terranav_jax.train.files import yaml_problem

            raise EvalError(f"--set {text!r}: the value is not valid YAML ({yaml_problem(e)})") from None
    return out


def format_metrics(m: dict) -> str:
    lines = []
    for k, title in M.METRIC_KEYS.items():
        v = m.get(k)
        lines.append(f"  {title:<45} {('n/a' if v is None else f'{v:.4g}'):>10}   [{k}]")
    lines.append(f"  {'(timeout / out of bounds / blow-up rate)':<45} "
                 f"{m['timeout_rate']:.3g} / {m['out_of_bounds_rate']:.3g} / {m['blowup_rate']:.3g}")
    lines.append(f"  {'(stuck at the end / of which timeouts)':<45} {m['stuck_rate']:.3g} / {m['timeout_stuck_rate']:.3g}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m terranav_jax.evaluate",
                                description="Greedy (or baseline) evaluation with the paper's seven metrics.")
    p.add_argument("--checkpoint", metavar="RUN", help="run folder or stage folder (greedy policy)")
    p.add_argument("--stage", help="stage of a run folder (default: its last stage with a checkpoint)")
    p.add_argument("--policy", choices=POLICIES, help="greedy (needs --checkpoint; the default with one), "
                   "random or straight (no checkpoint)")
    p.add_argument("--scenario", required=True, help="shipped scenario name or a YAML path")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=None, help="default: 0, or drawn at random for --protocol random")
    p.add_argument("--protocol", choices=PROTOCOLS, default="random")
    p.add_argument("--reward", metavar="PRESET[+TERM...]",
                   help=f"reward: a preset ({', '.join(REWARDS)}), optionally with terms added, e.g. R3+col "
                        "(default: the stage's; R without checkpoint)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, e.g. --set max_steps=50 --set start_goal.distance=[8,10]")
    p.add_argument("--trajectories", type=int, default=KEEP_TRAJECTORIES,
                   help="episodes whose world and trajectory go to the .npz (default %(default)s)")
    p.add_argument("--json", metavar="OUT", help="write metrics + records here (and OUT's .npz sidecar)")
    p.add_argument("--stuck-window", type=int, default=STUCK_WINDOW,
                   help="steps without progress that make an episode stuck (default %(default)s)")
    p.add_argument("--stuck-progress", type=float, default=STUCK_PROGRESS,
                   help="metres toward the goal that count as progress (default %(default)s)")
    p.add_argument("--stop-stuck", action="store_true", help="end a stuck episode there, as a failure")
    p.add_argument("--mirror", action="store_true", help="act on Q averaged with the mirrored world's "
                   "(left-right symmetric; twice the network's forward pass)")
    p.add_argument("--video", metavar="OUT", help="render one episode with MuJoCo's renderer to OUT (.gif, or "
                   ".mp4 with the video extra), every control step, in real time")
    p.add_argument("--video-episode", type=int, default=0, metavar="I", help="the episode --video renders "
                   "(default %(default)s; one of the first --trajectories)")
    args = p.parse_args(argv)
    try:
        if args.video:
            from terranav_jax.report.video import check_video_path

            why = check_video_path(args.video)
            if why:
                raise EvalError(f"--video {why}")
            if not 0 <= args.video_episode < args.episodes:
                raise EvalError(f"--video-episode: must be in [0, --episodes = {args.episodes}), "
                                f"got {args.video_episode}")
            args.trajectories = max(args.trajectories, args.video_episode + 1)
        policy_name = args.policy or ("greedy" if args.checkpoint else None)
        if policy_name is None:
            raise EvalError("give --checkpoint RUN (greedy policy) or --policy random|straight")
        if policy_name == "greedy":
            if not args.checkpoint:
                raise EvalError("--policy greedy needs --checkpoint RUN")
            policy = checkpoint_policy(args.checkpoint, args.stage, args.reward)
            skipped = later_stages_without_checkpoint(args.checkpoint, policy.stage) if args.stage is None else []
            if skipped:
                print(f"evaluate: note: evaluating stage {policy.stage!r} of {args.checkpoint}, its last stage with "
                      f"a checkpoint ({', '.join(skipped)} {'has' if len(skipped) == 1 else 'have'} none)",
                      file=sys.stderr)
        else:
            if args.checkpoint:
                raise EvalError(f"--policy {policy_name} takes no --checkpoint")
            policy = baseline_policy(policy_name, args.reward or "R")
        overrides = _parse_set(args.set)
        if args.json and Path(args.json).suffix == ".npz":
            raise EvalError(f"--json {args.json!r}: the trajectories go to the .npz beside the JSON file; "
                            f"name the JSON file something else (e.g. {Path(args.json).with_suffix('.json')})")
        enable_compilation_cache()
        env = make_eval_env(args.scenario, policy, args.protocol, overrides)
        if args.mirror:
            from terranav_jax.mirror import mirrored

            try:
                policy = mirrored(policy, env.actions)
            except ValueError as e:
                raise EvalError(f"--mirror: {e}") from None
        result = evaluate(args.scenario, policy, args.episodes, args.seed, args.protocol, overrides,
                          keep=args.trajectories, env=env, verbose=True, stuck_window=args.stuck_window,
                          stuck_progress=args.stuck_progress, stop_stuck=args.stop_stuck)
    except EvalError as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 2
    m = result.meta
    stage = f" ({m['stage']})" if m["stage"] else ""
    print(f"{m['variant']}{stage}{' (mirrored)' if m['mirror'] else ''} on {m['scenario']}: {m['episodes']} episodes, "
          f"protocol {m['protocol']}, seed {m['seed']}"
          + (" (drawn at random)" if m["seed_drawn"] else ""))
    print(format_metrics(result.metrics))
    if args.json:
        js, npz = result.save(args.json)
        print(f"wrote {js} and {npz}")
    if args.video:
        info = render_video(result, env, args.video_episode, args.video)
        print(f"wrote {info['path']}: episode {args.video_episode} ({info['outcome']}, {info['episode_steps']} "
              f"steps), {info['frames']} frames at {info['size'][0]}x{info['size'][1]}")
    return 0


def render_video(result: EvalResult, env, episode: int, path) -> dict:
    """One kept episode of `result` rendered by MuJoCo (report.video) at one frame a control step."""
    from terranav_jax.report.figures import episode_world
    from terranav_jax.report.video import render_episode

    length = int(result.records["episode_length"][episode])
    ends = [k for k in M.OUTCOMES if bool(result.records[k][episode])]
    info = render_episode(env, episode_world(result.worlds, episode), result.qpos[episode], length, path,
                          frames=length + 1, fps=max(1, round(1.0 / env.config.control_dt)))
    return {**info, "episode_steps": length, "outcome": ends[0] if ends else "unfinished"}


if __name__ == "__main__":
    sys.exit(main())
