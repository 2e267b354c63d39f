"""python -m terranav_jax.report RUN_OR_EVAL... [--out DIR] [--evaluate] (see the package docstring)."""

from __future__ import annotations

import argparse
import os
import sys


def main(argv=None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(prog="python -m terranav_jax.report",
                                description="Markdown reproduction report: Tables IV-VII, Figs. 4, 6-8, a video.")
    p.add_argument("inputs", nargs="*", metavar="[LABEL=]PATH",
                   help="run folders, evaluation JSONs or folders of them")
    p.add_argument("--out", default="report", help="output folder (default: %(default)s)")
    p.add_argument("--window", type=int, default=None, help="reward-curve smoothing window in episodes (default 20)")
    p.add_argument("--evaluate", action="store_true",
                   help="evaluate the checkpoints the tables need (and the baselines) first")
    p.add_argument("--episodes-v", type=int, default=None, help="episodes per Table V evaluation (default: "
                   "the paper's: 100, 100, 10)")
    p.add_argument("--episodes-vii", type=int, default=10, help="episodes per test scene (default %(default)s)")
    p.add_argument("--episodes-heldout", type=int, default=100, help="episodes per scene for each run's final "
                   "stage on (a)-(e) and the held-out scenes (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default %(default)s)")
    p.add_argument("--baselines", default="straight", help="comma list of no-network policies to evaluate with "
                   "--evaluate: straight, random, or none (default %(default)s)")
    p.add_argument("--no-video", action="store_true", help="skip the MuJoCo-rendered GIF")
    args = p.parse_args(argv)
    from terranav_jax import metrics as M
    from terranav_jax.report.build import build_report

    if args.evaluate:
        from terranav_jax.compilation_cache import enable_compilation_cache

        enable_compilation_cache()
    baselines = tuple(b for b in args.baselines.split(",") if b and b != "none")
    try:
        out = build_report(args.inputs, args.out, window=args.window or M.WINDOW, evaluate=args.evaluate,
                           episodes_v=args.episodes_v, episodes_vii=args.episodes_vii, seed=args.seed,
                           episodes_heldout=args.episodes_heldout, baselines=baselines, video=not args.no_video)
    except ValueError as e:
        print(f"report: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out['report']}")
    for k, v in out["figures"].items():
        print(f"  {k}: {v}")
    if out["problems"]:
        print("problems:\n  " + "\n  ".join(out["problems"]), file=sys.stderr)
    print(f"  video: {out['video_note']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
