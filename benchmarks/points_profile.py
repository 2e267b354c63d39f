"""Where the point cloud's time goes: its stages timed apart, per batched env step.

    .venv/bin/python benchmarks/points_profile.py [--n 256] [--reps 3] [--preset paper]

Stage 1 is map points + noise/outliers + crop + statistical outlier removal (`_stage_sor_batch`,
a chunk of envs at a time, as the env runs it),
stage 2 the choice of n_points of the survivors (`_stage_select`: compaction, or the largest
spacings when more survive). Both run under the same chunked vmap as `local_points`. For
comparison, in the same run: farthest-point sampling over the same survivors (the paper's
sampler, `farthest_point_sampling`: a sequential `fori_loop` of n_points steps over all C
candidates) and the brute-force C x C outlier removal (`sor_mask`). Also prints C, how many
points survive SOR and how often more than n_points do. Everything compiles as the env's
programs do (`xla_options`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.sensors_bench import KINDS, compare  # noqa: E402
from terranav_jax import xla_options  # noqa: E402
from terranav_jax.compilation_cache import enable_compilation_cache  # noqa: E402
from terranav_jax.env.sensors import PointConfig, local_points  # noqa: E402
from terranav_jax.env.sensors.batching import chunk_size, staged_vmap  # noqa: E402
from terranav_jax.env.sensors import outliers as SOR  # noqa: E402
from terranav_jax.env.sensors import points as PT  # noqa: E402
from terranav_jax.env.sensors import sampling as SMP  # noqa: E402
from terranav_jax.env.sensors.points import _stage_select, _stage_sor_batch  # noqa: E402
from terranav_jax.env.sensors.synthetic import random_world  # noqa: E402


def chunk_skips(cfg, hf, obs, pos, R, keys) -> dict:
    """What each chunk of the map + SOR stage computed (`mean_knn_structured`'s return_skips):
    {"obstacles": (n_chunks,) bool, "cross": (n_chunks,) bool}, chunked as the env chunks."""
    P, ok = xla_options.jit(jax.vmap(lambda *a: PT.map_points(cfg, *a)))(hf, obs, pos, R, keys)
    lat_i, lat_j = jax.vmap(lambda P, R: SOR.lattice_coords(cfg, P, R))(P, R)
    knn = xla_options.jit(lambda *a: SOR.mean_knn_structured(cfg, *a, cfg.obstacle_points, return_skips=True)[1])
    c = chunk_size(cfg.env_chunk, P.shape[0])
    out = [jax.device_get(knn(*(x[i:i + c] for x in (P, ok, lat_i, lat_j)))) for i in range(0, P.shape[0], c)]
    return {k: np.array([o[k] for o in out]) for k in ("obstacles", "cross")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--preset", choices=("paper", "cpu"), default="paper")
    args = ap.parse_args(argv)
    enable_compilation_cache()
    cfg = PointConfig.paper() if args.preset == "paper" else PointConfig.cpu()
    keys = jax.random.split(jax.random.PRNGKey(0), args.n)
    hf, obs, pos, R = jax.jit(jax.vmap(random_world))(keys)
    sor = jax.vmap(staged_vmap([(lambda *a: _stage_sor_batch(cfg, *a), cfg.env_chunk, True)]))
    select = jax.vmap(staged_vmap([(lambda *a: _stage_select(cfg, *a), cfg.select_chunk)]))
    whole = jax.vmap(lambda *a: local_points(cfg, *a))
    r1 = compare({"map + SOR": sor, "whole local_points": whole}, (hf, obs, pos, R, keys), args.reps)
    P, keep, spacing = xla_options.jit(sor)(hf, obs, pos, R, keys)
    r2 = compare({"select n_points": select}, (P, keep, spacing), args.reps)

    def fps_stage(P, keep):
        idx, n_valid = SMP.farthest_point_sampling(P, keep, cfg.n_points)
        return P[idx], n_valid

    def brute_sor(hf, obs, pos, R, key):
        P, ok = PT.map_points(cfg, hf, obs, pos, R, key)
        return SOR.sor_mask(cfg, P, ok)

    r3 = compare({"reference: FPS over the survivors": jax.vmap(staged_vmap([(fps_stage, cfg.select_chunk)]))},
                 (P, keep), args.reps)
    r4 = compare({"reference: map + brute-force C x C SOR": jax.vmap(staged_vmap([(brute_sor, cfg.env_chunk)]))},
                 (hf, obs, pos, R, keys), args.reps)
    C = P.shape[1]
    kept = np.asarray(keep).sum(1)
    skips = chunk_skips(cfg, hf, obs, pos, R, keys)
    print(f"# point cloud profile, preset {args.preset}: N = {args.n}, n_points = {cfg.n_points}, "
          f"C = {C} candidates; survivors of SOR per env: mean {kept.mean():.0f}, more than n_points in "
          f"{np.mean(kept > cfg.n_points):.0%} of the envs; obstacle kinds {KINDS}; chunks of {cfg.env_chunk} envs "
          f"that skipped the solids' queries {1 - skips['obstacles'].mean():.0%}, the other solids' points "
          f"{1 - skips['cross'].mean():.0%}")
    print("| stage | ms / batch (wall) | ms / batch (CPU) | share of whole (wall) |")
    print("|---|---|---|---|")
    total = r1["whole local_points"]["wall_s"]
    for name, r in {**r1, **r2, **r3, **r4}.items():
        print(f"| {name} | {r['wall_s'] * 1e3:.0f} | {r['cpu_s'] * 1e3:.0f} | {r['wall_s'] / total:.0%} |")


if __name__ == "__main__":
    main()
