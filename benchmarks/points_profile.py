"""Where the point cloud's time goes: its two stages timed apart, per batched env step.

    .venv/bin/python benchmarks/points_profile.py [--n 256] [--reps 3] [--preset paper]

Stage 1 is map points + noise/outliers + crop + statistical outlier removal (`_stage_sor`),
stage 2 farthest-point sampling to n_points (`_stage_fps`, a sequential `fori_loop` of
n_points steps over all C candidates). Both run under the same chunked vmap as
`local_points`. Also prints C and the FPS work, n_points * C distance updates per env.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402

from benchmarks.sensors_bench import KINDS, _cache, compare  # noqa: E402
from terranav_jax.env.sensors import PointConfig, local_points  # noqa: E402
from terranav_jax.env.sensors.batching import staged_vmap  # noqa: E402
from terranav_jax.env.sensors.points import _stage_fps, _stage_sor  # noqa: E402
from terranav_jax.env.sensors.synthetic import random_world  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--preset", choices=("paper", "cpu"), default="paper")
    args = ap.parse_args(argv)
    _cache()
    cfg = PointConfig.paper() if args.preset == "paper" else PointConfig.cpu()
    keys = jax.random.split(jax.random.PRNGKey(0), args.n)
    hf, obs, pos, R = jax.jit(jax.vmap(random_world))(keys)
    sor = jax.vmap(staged_vmap([(lambda *a: _stage_sor(cfg, *a), cfg.env_chunk)]))
    fps = jax.vmap(staged_vmap([(lambda *a: _stage_fps(cfg, *a), cfg.fps_chunk)]))
    whole = jax.vmap(lambda *a: local_points(cfg, *a))
    r1 = compare({"map + SOR": sor, "whole local_points": whole}, (hf, obs, pos, R, keys), args.reps)
    P, keep = jax.jit(sor)(hf, obs, pos, R, keys)
    r2 = compare({"FPS": fps}, (P, keep), args.reps)
    C = P.shape[1]
    print(f"# point cloud profile, preset {args.preset}: N = {args.n}, n_points = {cfg.n_points}, "
          f"C = {C} candidates, FPS = {cfg.n_points * C:,} distance updates per env; obstacle kinds {KINDS}")
    print("| stage | ms / batch (wall) | ms / batch (CPU) | share of whole (wall) |")
    print("|---|---|---|---|")
    total = r1["whole local_points"]["wall_s"]
    for name, r in {**r1, **r2}.items():
        print(f"| {name} | {r['wall_s'] * 1e3:.0f} | {r['cpu_s'] * 1e3:.0f} | {r['wall_s'] / total:.0%} |")


if __name__ == "__main__":
    main()
