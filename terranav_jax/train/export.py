"""A trained stage as a small model folder: its parameters without the training state.

    python -m terranav_jax.train.export RUN_OR_STAGE --out DIR [--stage NAME]

A training checkpoint holds the replay buffer, the optimiser state and the envs (tens of MB);
a model folder holds what a policy needs (a cpu-preset network: about a megabyte):

    DIR/config.yaml                        the run's resolved config (the stage's network, sensors, reward)
    DIR/<stage>/checkpoints/<iteration>/   the stage's parameters (its selected ones with select_best)
    DIR/<stage>/done.json                  the stage's results (test evaluation), when it finished

`python -m terranav_jax.evaluate --checkpoint DIR` and a later stage's `load: {module: DIR/<stage>}`
read it like a run folder; it cannot resume training. The folder is written beside DIR and
renamed into place, so it is whole or absent.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path


class ExportError(ValueError):
    """A bad source or destination: one line naming it."""


def export_params(stage_dir, target) -> None:
    """The parameters of a stage folder's newest checkpoint (its selected ones with select_best)
    as a params-only checkpoint in the stage folder `target`."""
    from terranav_jax.train import checkpoint as ckpt_lib

    stage_dir = Path(stage_dir)
    step = ckpt_lib.complete_steps(stage_dir / "checkpoints")[-1]
    meta = ckpt_lib.read_meta(stage_dir, step)
    ckpt_lib.save_params_only(target, step, ckpt_lib.load_params(stage_dir, step), {**meta, "source": str(stage_dir)})


def export_model(source, out_dir, stage: str | None = None) -> Path:
    """Writes the model folder of `source` (a run folder: its last stage with a checkpoint, or
    `stage`; or a stage folder) to `out_dir`; returns out_dir."""
    from terranav_jax.policies import EvalError, find_stage

    try:
        _, st, stage_dir = find_stage(source, stage)
    except EvalError as e:
        raise ExportError(str(e).replace("--checkpoint: ", "")) from None
    out_dir = Path(out_dir)
    if out_dir.exists():
        raise ExportError(f"--out {str(out_dir)!r} exists; remove it or name another folder")
    tmp = out_dir.with_name(out_dir.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copy2(stage_dir.parent / "config.yaml", tmp / "config.yaml")
    export_params(stage_dir, tmp / st.name)
    if (stage_dir / "done.json").exists():
        shutil.copy2(stage_dir / "done.json", tmp / st.name / "done.json")
    tmp.rename(out_dir)
    return out_dir


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m terranav_jax.train.export",
                                description="A trained stage's parameters as a small model folder.")
    p.add_argument("source", help="run folder (runs/<name>-<time>/) or stage folder (runs/<run>/<stage>/)")
    p.add_argument("--out", required=True, help="the model folder to write (must not exist)")
    p.add_argument("--stage", help="stage of a run folder (default: its last stage with a checkpoint)")
    args = p.parse_args(argv)
    try:
        out = export_model(args.source, args.out, args.stage)
    except ExportError as e:
        print(f"export: error: {e}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
