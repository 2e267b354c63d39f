"""`python -m terranav_jax.nets [--preset paper|cpu] [--time]`: params and FLOPs per network.

FLOPs are XLA's compiled cost analysis of one observation's forward pass (4 frames, and
the preset's point count), a multiply-add counted as 2. `--time` also measures, for the
chosen preset(s), one DQN gradient step at batch 32 and one forward of 256 observations
(median wall, min wall and median process-CPU time over 50 runs: when other processes
share the cores, the min is the better estimate of the uncontended time).
"""

from __future__ import annotations

import argparse

from terranav_jax.nets.config import PRESETS, VARIANTS, get_variant
from terranav_jax.nets.profile import describe, time_forward, time_train_step


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), action="append", help="default: all presets")
    parser.add_argument("--variant", choices=sorted(VARIANTS), action="append", help="default: all variants")
    parser.add_argument("--no-flops", action="store_true", help="skip compiling for the cost analysis")
    parser.add_argument("--time", action="store_true", help="also time train step (B=32) and forward (B=256)")
    parser.add_argument("--train-batch", type=int, default=32)
    parser.add_argument("--forward-batch", type=int, default=256)
    args = parser.parse_args(argv)

    header = f"{'preset':7} {'network':17} {'params':>12} {'GFLOP/obs':>10}"
    if args.time:
        step_col = f"DQN step B={args.train_batch} (median/min/cpu)"
        forward_col = f"forward B={args.forward_batch} (median/min/cpu)"
        header += f"  {step_col:>30}  {forward_col:>31}"
    print(header)
    for preset in args.preset or ["paper", "cpu"]:
        for variant in args.variant or list(VARIANTS):
            cfg = get_variant(variant, preset)
            row = describe(cfg, flops=not args.no_flops)
            gflop = f"{row['gflop']:10.4f}" if "gflop" in row else f"{'-':>10}"
            line = f"{preset:7} {variant:17} {row['params']:12,d} {gflop}"
            if args.time:
                step = time_train_step(cfg, args.train_batch)
                forward = time_forward(cfg, args.forward_batch)
                line += "  " + " / ".join(f"{t * 1e3:6.1f}" for t in step) + " ms"
                line += "     " + " / ".join(f"{t * 1e3:6.1f}" for t in forward) + " ms"
            print(line, flush=True)
    if not args.no_flops:
        print("GFLOP/obs: XLA's compiled cost_analysis of one observation's forward (multiply-add = 2).")


if __name__ == "__main__":
    main()
