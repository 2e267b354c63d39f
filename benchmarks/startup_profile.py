"""Where a trainer's start-up goes: building it, its first state, its first chunk, and how many
times the env's `reset` and `transition` were traced on the way.

    python benchmarks/startup_profile.py [CACHE_DIR] [--config configs/X.yaml --stage NAME]

Default: the test suite's tiny stage (tests/tiny.py) with the suite's XLA flags, so that the
figures are those of one test that trains. With a warm CACHE_DIR (run it twice) the compiles
are cache reads and what is left is Python: tracing, lowering, and running. Without
CACHE_DIR a new temporary folder is used (cold). Times in seconds, wall clock.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cache", nargs="?", default=None, help="persistent compilation cache folder")
    p.add_argument("--config", default=None, help="a run config (default: the suite's tiny stage)")
    p.add_argument("--stage", default=None, help="the stage to start (default: the first)")
    args = p.parse_args(argv)
    t_start = time.time()
    import jax

    jax.config.update("jax_compilation_cache_dir", args.cache or tempfile.mkdtemp(prefix="startup-cache-"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    from terranav_jax.env.ugv_env import UGVEnv
    from terranav_jax.train.dqn import make_train
    from terranav_jax.train.resolve import net_config

    if args.config is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from tiny import tiny_config

        cfg = tiny_config(tempfile.mkdtemp(prefix="startup-runs-"))
    else:
        from terranav_jax.train.config import load_config

        cfg = load_config(args.config, check_sources=False)
    stage = next((s for s in cfg.stages if s.name == args.stage), None) if args.stage else cfg.stages[0]
    if stage is None:
        print(f"{args.config}: no stage {args.stage!r}", file=sys.stderr)
        return 2
    traces = {"reset": 0, "transition": 0}
    for name in traces:
        body = getattr(UGVEnv, f"_{name}")

        def counted(self, *a, _body=body, _name=name):
            traces[_name] += 1
            return _body(self, *a)
        setattr(UGVEnv, f"_{name}", counted)

    t0 = time.time()
    trainer = make_train(stage, net_config(cfg, stage))
    t1 = time.time()
    state = jax.block_until_ready(trainer.init_state(jax.random.PRNGKey(0)))
    t2 = time.time()
    jax.block_until_ready(trainer.chunk(state))
    t3 = time.time()
    print(f"{cfg.name}/{stage.name}: imports + config {t0 - t_start:.1f} s, make_train {t1 - t0:.1f} s, "
          f"init_state {t2 - t1:.1f} s, first chunk {t3 - t2:.1f} s, total {t3 - t_start:.1f} s; "
          f"traces: reset {traces['reset']}, transition {traces['transition']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
