"""Throughput benchmark: MJX env steps/s per batch size and sensing mode, against native MuJoCo.

    python -m terranav_jax.benchmark [--json out.json] [--sizes 1,16,64,256,1024]
        [--modes physics,depth,points,full] [--steps 20] [--plot bench.png] [--train]

For every (N, mode) it reports compile time, env-steps/s (VecEnv.step with auto-reset, the
path training uses) and peak host memory. The reference is the same vehicle on the same
terrains stepped by native MuJoCo C through `mujoco.rollout` with one thread per core, fed
from `env.to_mujoco`, with the wheel targets held constant (open loop: rollout has no
controller callback). Output: a markdown table on stdout, optional JSON and a plot.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

MODES = ("physics", "depth", "points", "full")


def _enable_cache():
    cache = Path(__file__).resolve().parents[1] / ".cache" / "jax"
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))


def sensor_config(mode: str, preset: str = "paper"):
    """The env's sensing for a mode: none, depth only, points only, or depth + points."""
    if mode == "physics":
        return None
    from terranav_jax.env.sensors import SensorConfig

    modalities = {"depth": ("depth",), "points": ("points",), "full": ("depth", "points")}[mode]
    return SensorConfig.make(modalities, preset=preset)


def make_bench_env(mode: str, scenario: str = "rugged_obstacle", preset: str = "paper"):
    from terranav_jax.env import EnvConfig, make_env

    return make_env(scenario, config=EnvConfig(sensors=sensor_config(mode, preset), auto_reset=False))


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_mjx(env, n: int, steps: int, seed: int = 0) -> dict:
    from terranav_jax.env.vec import VecEnv

    venv = VecEnv(env, n)
    reset = jax.jit(venv.reset)
    step = jax.jit(venv.step)
    state = reset(jax.random.PRNGKey(seed))
    actions = jax.random.randint(jax.random.PRNGKey(seed + 1), (steps, n), 0, env.num_actions)
    t0 = time.perf_counter()
    state = jax.block_until_ready(step(state, actions[0]))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(steps):
        state = step(state, actions[i])
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0
    return {"compile_s": compile_s, "env_steps_per_s": n * steps / wall, "wall_s": wall,
            "peak_rss_mib": peak_rss_mib(), "state": state}


def time_native(env, n: int, steps: int, seed: int = 0, threads: int | None = None) -> dict:
    """Native MuJoCo C on the same worlds, all cores, open-loop constant wheel targets."""
    import mujoco
    from mujoco import rollout

    threads = threads or os.cpu_count() or 1
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed), n))
    models, datas0 = [], []
    for i in range(n):
        m, d = env.to_mujoco(jax.tree.map(lambda a: a[i], states))
        models.append(m)
        datas0.append(d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    size = mujoco.mj_stateSize(models[0], spec)
    init = np.zeros((n, size))
    for i, (m, d) in enumerate(zip(models, datas0)):
        mujoco.mj_getState(m, d, init[i], spec)
    nstep = steps * env.config.substeps
    wheel = 0.8 / 0.15  # 0.8 m/s straight ahead
    control = np.full((n, nstep, models[0].nu), wheel)
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    rollout.rollout(models, datas, init[:, :], control[:, :2])  # warm the thread pool
    t0 = time.perf_counter()
    state, _ = rollout.rollout(models, datas, init, control)
    wall = time.perf_counter() - t0
    assert np.isfinite(state).all()
    return {"env_steps_per_s": n * steps / wall, "physics_steps_per_s": n * nstep / wall,
            "threads": threads, "wall_s": wall}


def time_training(iterations: int = 3) -> dict | None:
    """Training iterations/s and env-steps/s inside the jitted loop (tiny pose stage)."""
    try:
        from terranav_jax.train.run import benchmark_training
    except ImportError:
        return None
    return benchmark_training(iterations)


def plot(results: list[dict], native: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for mode in MODES:
        rows = sorted((r for r in results if r["mode"] == mode), key=lambda r: r["n"])
        if rows:
            ax.plot([r["n"] for r in rows], [r["env_steps_per_s"] for r in rows], "o-", label=f"MJX {mode}")
    rows = sorted(native.values(), key=lambda r: r["n"])
    if rows:
        ax.plot([r["n"] for r in rows], [r["env_steps_per_s"] for r in rows], "k--s", label="native MuJoCo (rollout)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("number of envs N")
    ax.set_ylabel("env steps / s (0.1 s control step)")
    ax.set_title(f"terranav_jax throughput on {jax.devices()[0].device_kind}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,16,64,256,1024")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--preset", default="paper", help="sensor resolution preset (paper: 100x100, 1024 points)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--no-native", action="store_true")
    ap.add_argument("--train", action="store_true", help="also time the training loop")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        ap.error(f"--sizes: expected comma-separated integers, got {args.sizes!r}")
    modes = args.modes.split(",")
    bad = [m for m in modes if m not in MODES]
    if bad or any(s < 1 for s in sizes) or args.steps < 1:
        ap.error(f"--modes must be from {MODES}, --sizes and --steps positive (got {bad or args.sizes})")
    _enable_cache()
    device = jax.devices()[0]
    print(f"# terranav_jax benchmark: {platform.node()} {device.platform} {device.device_kind}, "
          f"{len(jax.devices())} device(s), {os.cpu_count()} cores, {args.steps} steps per point")
    results, native = [], {}
    for mode in modes:
        env = make_bench_env(mode, preset=args.preset)
        for n in sizes:
            r = time_mjx(env, n, args.steps)
            r.pop("state")
            results.append({"mode": mode, "n": n, **r})
            print(f"  {mode:8s} N={n:5d}  {r['env_steps_per_s']:9.0f} env-steps/s  compile {r['compile_s']:6.1f}s", flush=True)
            if mode == "physics" and not args.no_native:
                native[n] = {"n": n, **time_native(env, n, args.steps)}
    print()
    print("| mode | N | env-steps/s | compile (s) | peak host RSS (MiB) | x native MuJoCo |")
    print("|---|---|---|---|---|---|")
    for r in results:
        ratio = r["env_steps_per_s"] / native[r["n"]]["env_steps_per_s"] if r["n"] in native else float("nan")
        print(f"| {r['mode']} | {r['n']} | {r['env_steps_per_s']:.0f} | {r['compile_s']:.1f} | {r['peak_rss_mib']:.0f} | {ratio:.2f} |")
    for n, r in sorted(native.items()):
        print(f"| native MuJoCo ({r['threads']} threads) | {n} | {r['env_steps_per_s']:.0f} | - | - | 1.00 |")
    train = time_training() if args.train else None
    if train:
        print(f"\ntraining loop: {train}")
    out = {"device": device.device_kind, "platform": device.platform, "steps": args.steps,
           "results": results, "native": list(native.values()), "training": train}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    if args.plot:
        plot(results, native, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
