"""SHA-256 of the final training state of tests/tiny.py's config: run it before and after a
refactor that must leave training unchanged; equal hashes mean bit-identical parameters,
optimiser state and replay buffer.

    python scripts/tiny_fingerprint.py [--iterations N]
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=12, help="training iterations (a multiple of 6)")
    args = ap.parse_args()
    import jax
    import numpy as np

    import terranav_jax
    from terranav_jax.compilation_cache import enable_compilation_cache
    from terranav_jax.train import checkpoint as ckpt_lib
    from terranav_jax.train.dqn import make_train
    from terranav_jax.train.run import StopFlag, run_stage

    try:
        from terranav_jax.train.resolve import net_config
    except ImportError:  # a tree from before train/resolve.py (the comparison's "before")
        from terranav_jax.train.config import net_config
    sys.path.insert(0, str(Path(terranav_jax.__file__).resolve().parents[1] / "tests"))  # that tree's tiny.py
    from tiny import tiny_config

    enable_compilation_cache()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = tiny_config(tmp, iterations=args.iterations)
        stage = cfg.stages[0]
        trainer = make_train(stage, net_config(cfg, stage))
        run_stage(Path(tmp) / "run", cfg, 0, StopFlag(), progress=False, trainer=trainer)
        like = jax.device_get(trainer.init_state(jax.random.PRNGKey(0)))
        state, _ = ckpt_lib.StageCheckpointer(Path(tmp) / "run" / "a").restore(like)
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(jax.device_get(state))[0]:
        a = np.asarray(leaf)
        h.update(jax.tree_util.keystr(path).encode() + str(a.dtype).encode() + a.tobytes())
    print(f"{h.hexdigest()}  tiny config, {args.iterations} iterations, final TrainState")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
