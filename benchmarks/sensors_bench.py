"""Sensor throughput at N envs (each with its own 128 x 128 height field and 10 obstacle slots).

    .venv/bin/python benchmarks/sensors_bench.py [--n 256] [--reps 5] [--accuracy 4] [--env]

* depth: images/s of the fast caster (`DepthConfig()`, azimuth columns) and of the reference
  per-pixel march (64 steps + 5 bisections), timed in the same run, interleaved, best of
  ``--reps`` (wall clock, and this process's CPU time: the machine is shared);
* accuracy (``--accuracy K``): share of pixels within max(2 cm, 1%) of mujoco.mj_ray on K
  random tilted (<= 20 deg) states, for both methods;
* point cloud: `local_points` for the cpu (128 points) and paper (1024 points) presets;
* full sensing: `sense` with depth + points, both presets, per batched env step;
* ``--env``: env steps/s of the real env (terranav_jax.benchmark.make_bench_env), physics only
  against physics + depth + points (cpu and paper presets).

All timings of one run come from the same process; compare only numbers from one run. Every
timed function compiles through `terranav_jax.xla_options`, as the env's programs that call the
sensors do (XLA's default options round and time the point cloud's small dots differently).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from terranav_jax import xla_options  # noqa: E402
from terranav_jax.env.model import ModelSpec  # noqa: E402
from terranav_jax.env.sensors import (  # noqa: E402
    DepthConfig,
    PointConfig,
    SensorConfig,
    camera_pose,
    local_points,
    render_depth,
    sense,
)
from terranav_jax.compilation_cache import enable_compilation_cache  # noqa: E402
from terranav_jax.env.sensors.synthetic import random_world  # noqa: E402

KINDS = tuple(int(k) for k in ModelSpec().obstacle_kinds)


def compare(fns: dict, args, reps: int) -> dict:
    """Compile each fn (as the env's programs are, `xla_options`), then time them interleaved;
    best wall and CPU seconds of reps."""
    out = {}
    jitted = {}
    for name, fn in fns.items():
        f = xla_options.jit(fn)
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        jitted[name] = f
        out[name] = {"compile_s": time.perf_counter() - t0, "wall_s": np.inf, "cpu_s": np.inf}
    for _ in range(reps):
        for name, f in jitted.items():
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(f(*args))
            out[name]["wall_s"] = min(out[name]["wall_s"], time.perf_counter() - t0)
            out[name]["cpu_s"] = min(out[name]["cpu_s"], time.process_time() - c0)
    return out


def accuracy(cfgs: dict, n_states: int) -> dict:
    from terranav_jax.env.sensors import oracle

    rates = {k: [] for k in cfgs}
    fns = {k: jax.jit(lambda hf, obs, p, R, c=c: render_depth(c, hf, obs, *camera_pose(p, R))) for k, c in cfgs.items()}
    for s in range(n_states):
        hf, obs, p, R = random_world(jax.random.PRNGKey(1000 + s), max_tilt_deg=20.0)
        m, d = oracle.mujoco_world(hf, obs, p, R)
        ref = oracle.mujoco_depth(DepthConfig(), m, d)
        for k, f in fns.items():
            img = np.asarray(f(hf, obs, p, R))
            rates[k].append(float(np.mean(np.abs(img - ref) <= np.maximum(0.02, 0.01 * ref))))
    return rates


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--accuracy", type=int, default=4, help="states checked against mj_ray (0: skip)")
    ap.add_argument("--variants", action="store_true", help="also time depth-camera trade-off settings")
    ap.add_argument("--env", action="store_true", help="also time the env: physics only vs + depth + points")
    args = ap.parse_args(argv)
    enable_compilation_cache()
    n = args.n
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    hf, obs, pos, R = jax.jit(jax.vmap(random_world))(keys)
    cam_pos, cam_xmat = jax.vmap(camera_pose)(pos, R)
    print(f"# sensors benchmark, N = {n}, {jax.devices()[0].device_kind}, jax {jax.__version__}")

    # ---------------------------------------------------------------- depth
    cfgs = {
        "columns (DepthConfig())": DepthConfig(obstacle_kinds=KINDS),
        "reference march 64+5": DepthConfig(method="reference", obstacle_kinds=KINDS),
    }
    if args.variants:
        cfgs["columns, 2 x width planes"] = DepthConfig(obstacle_kinds=KINDS, n_columns=200)
        cfgs["columns, 0 Newton steps"] = DepthConfig(obstacle_kinds=KINDS, newton_steps=0)
        cfgs["columns, one wide vmap (env_chunk=N)"] = DepthConfig(obstacle_kinds=KINDS, env_chunk=n)
        cfgs["exact per-pixel walk"] = DepthConfig(method="exact", obstacle_kinds=KINDS)
    res = compare({k: (lambda c: jax.vmap(lambda *a: render_depth(c, *a)))(c) for k, c in cfgs.items()},
                  (hf, obs, cam_pos, cam_xmat), args.reps)
    ref_wall = res["reference march 64+5"]["wall_s"]
    ref_cpu = res["reference march 64+5"]["cpu_s"]
    print("\n## depth camera, 100 x 100, one image per env\n")
    print("| method | compile s | ms / batch (wall) | images/s (wall) | ms / batch (CPU) | x reference (wall / CPU) |")
    print("|---|---|---|---|---|---|")
    for k, r in res.items():
        print(f"| {k} | {r['compile_s']:.1f} | {r['wall_s'] * 1e3:.0f} | {n / r['wall_s']:.0f} | {r['cpu_s'] * 1e3:.0f} "
              f"| {ref_wall / r['wall_s']:.2f} / {ref_cpu / r['cpu_s']:.2f} |")
    if args.accuracy > 0:
        acc_cfgs = {k: c for k, c in cfgs.items() if "one wide vmap" not in k}
        rates = accuracy(acc_cfgs, args.accuracy)
        print(f"\n## accuracy: share of pixels within max(2 cm, 1%) of mj_ray, {args.accuracy} states, tilt <= 20 deg\n")
        print("| method | mean | min |")
        print("|---|---|---|")
        for k, v in rates.items():
            print(f"| {k} | {np.mean(v):.5f} | {np.min(v):.5f} |")

    # ---------------------------------------------------------------- points and full sensing
    pres = {"cpu": PointConfig.cpu(), "paper": PointConfig.paper()}
    fns = {f"points {k} ({c.n_points})": (lambda c: jax.vmap(lambda *a: local_points(c, *a)))(c) for k, c in pres.items()}
    for preset in ("cpu", "paper"):
        sc = SensorConfig.make(("depth", "points"), preset=preset, obstacle_kinds=KINDS)
        fns[f"sense depth+points ({preset})"] = (lambda sc: jax.vmap(lambda *a: sense(sc, *a)))(sc)
    res2 = compare(fns, (hf, obs, pos, R, keys), args.reps)
    print("\n## point cloud and full sensing, per batched env step\n")
    print("| what | compile s | ms / batch (wall) | us / env (wall) | ms / batch (CPU) |")
    print("|---|---|---|---|---|")
    for k, r in res2.items():
        print(f"| {k} | {r['compile_s']:.1f} | {r['wall_s'] * 1e3:.0f} | {r['wall_s'] / n * 1e6:.0f} | {r['cpu_s'] * 1e3:.0f} |")

    # ---------------------------------------------------------------- the env
    if args.env:
        from terranav_jax.benchmark import make_bench_env
        from terranav_jax.env.vec import VecEnv

        cases, fns = {}, {}
        for mode, preset in (("physics", "cpu"), ("depth", "cpu"), ("full", "cpu"), ("full", "paper")):
            env = make_bench_env(mode, preset=preset)
            venv = VecEnv(env, n)
            state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
            acts = jax.random.randint(jax.random.PRNGKey(1), (n,), 0, env.num_actions)
            name = f"{mode} ({preset})" if mode != "physics" else "physics only"
            cases[name] = (state, acts)
            # the whole next state is returned, so no observation is dead code
            fns[name] = (lambda venv, name: (lambda c: venv.step(*c[name])))(venv, name)
        res3 = compare(fns, (cases,), args.reps)
        base = res3["physics only"]
        print("\n## env steps/s (VecEnv.step, auto-reset), physics only vs physics + sensing\n")
        print("| mode | env steps/s (wall) | ms / step (CPU) | throughput x physics only (wall / CPU) |")
        print("|---|---|---|---|")
        for k, r in res3.items():
            print(f"| {k} | {n / r['wall_s']:.0f} | {r['cpu_s'] * 1e3:.0f} | {base['wall_s'] / r['wall_s']:.2f} / {base['cpu_s'] / r['cpu_s']:.2f} |")


if __name__ == "__main__":
    main()
