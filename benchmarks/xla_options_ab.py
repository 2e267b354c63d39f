"""A stage's training chunk compiled with XLA's defaults and with terranav_jax.xla_options, timed
in one process, interleaved (this machine's speed drifts between processes): alone, and two
copies side by side in two threads, as the curriculum runs its restarts.

    python benchmarks/xla_options_ab.py [CONFIG=configs/stage4_full.yaml] [NUM_ENVS]

Each variant runs 3 rounds of one chunk (the config's chunk_iterations) from the same state,
after a warm-up chunk that fills the replay; prints env-steps/s (both threads together for the
pair), median and all rounds; first, each variant's compile time.
"""

import statistics
import sys
import threading
import time

import jax

from terranav_jax import xla_options
from terranav_jax.benchmark import file_stage_config
from terranav_jax.train.learners import make_trainer
from terranav_jax.train.resolve import net_config

ROUNDS = 3


def main(path: str = "configs/stage4_full.yaml", num_envs: int | None = None) -> None:
    options = xla_options.compiler_options()
    xla_options.CPU_OPTIONS = {}  # trace once with no option; each variant adds its own at compile
    cfg, stage = file_stage_config(path, num_envs)
    n, its = stage.collection.num_envs, stage.collection.chunk_iterations
    trainer = make_trainer(stage, net_config(cfg, stage), devices=None, keep=False)
    state = jax.block_until_ready(trainer.init_state(jax.random.PRNGKey(0)))
    lowered = trainer.chunk.lower(state)
    progs = {}
    for name, opts in (("xla_defaults", {}), ("xla_options", options)):
        t0 = time.perf_counter()
        progs[name] = lowered.compile(compiler_options=opts)
        print(f"{path} {n} envs, {name:12s}: compiled in {time.perf_counter() - t0:5.1f} s", flush=True)
    copy = jax.jit(lambda s: jax.tree_util.tree_map(lambda x: x.copy(), s))
    state, _ = jax.block_until_ready(progs["xla_defaults"](state))  # fills the replay, starts learning
    for lanes in (1, 2):
        rates = {k: [] for k in progs}
        for _ in range(ROUNDS):
            for name, prog in progs.items():
                states = [jax.block_until_ready(copy(state)) for _ in range(lanes)]
                threads = [threading.Thread(target=lambda s=s: jax.block_until_ready(prog(s))) for s in states]
                t0 = time.perf_counter()
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                rates[name].append(lanes * its * n / (time.perf_counter() - t0))
        for name, r in rates.items():
            print(f"{path} {n} envs, {lanes} side by side, {name:12s}: median {statistics.median(r):6.0f} "
                  f"env-steps/s, rounds {[round(x) for x in r]}", flush=True)


if __name__ == "__main__":
    main(*(sys.argv[1:2] or []), *(int(a) for a in sys.argv[2:3]))
