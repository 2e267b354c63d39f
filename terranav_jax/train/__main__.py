"""python -m terranav_jax.train [--config FILE] [--resume RUN_DIR] [key=value ...]

With no arguments: the default CPU curriculum, configs/curriculum.yaml (cpu net preset).
"""

from __future__ import annotations

import argparse
import sys

from terranav_jax.exits import exit_now


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m terranav_jax.train",
        description="Train the DifeNet dueling DQN: curriculum + modal separation (Table II).",
        epilog="overrides: top-level keys (seed=1, net.lstm_hidden=64), a stage key for every stage "
               "(iterations=1000), or one stage (stages.0.batch_size=64, stages.stage2_image.num_envs=8)",
    )
    parser.add_argument("--config", help="YAML config (default: configs/curriculum.yaml)")
    parser.add_argument("--resume", metavar="RUN_DIR",
                        help="continue an interrupted run exactly (key=value overrides: only keys such as "
                             "iterations or lr that a checkpoint allows to change)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dry-run", action="store_true", help="validate and print the resolved config, then exit")
    parser.add_argument("overrides", nargs="*", metavar="key=value")
    args = parser.parse_args(argv)

    import yaml

    from terranav_jax.train.config import ConfigError, load_config, to_dict

    try:
        if args.resume:
            if args.config:
                raise ConfigError("--resume continues a run with its saved config (plus key=value overrides, "
                                  "e.g. a larger iterations or a smaller lr); drop --config")
            from terranav_jax.train.rundir import read_run_config

            cfg = read_run_config(args.resume, args.overrides)
        else:
            cfg = load_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        return 0

    from terranav_jax.train.checkpoint import CheckpointError
    from terranav_jax.train.files import RunFileError
    from terranav_jax.compilation_cache import enable_compilation_cache
    from terranav_jax.train.logs import describe
    from terranav_jax.train.run import TrainingDiverged, run

    enable_compilation_cache()
    try:
        out = run(cfg, args.resume, progress=not args.no_progress)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    except (TrainingDiverged, CheckpointError, RunFileError) as e:
        print(f"[train] stopped: {e}", file=sys.stderr)
        return exit_now(1, __name__)
    except KeyboardInterrupt:  # the second Ctrl-C: the training threads are not waited for
        print("\n[train] aborted without saving", file=sys.stderr)
        return exit_now(130, __name__)
    for r in out["stages"].values():
        print(describe(r))
    if out.get("interrupted"):
        print(f"interrupted; continue with: python -m terranav_jax.train --resume {out['run_dir']}")
        return 130
    print(f"total wall time {out['total_wall_s'] / 60:.1f} min; run directory {out['run_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
