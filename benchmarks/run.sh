#!/usr/bin/env bash
# Full benchmark (env stepping per N and mode vs native MuJoCo, plus the training loop),
# written to benchmarks/results/: bench.json, bench.md (markdown tables), bench.png, bench.log.
# Every device is used where N divides over them (--devices auto); pass --devices 1 for one.
# Usage: benchmarks/run.sh [extra args, e.g. --sizes 1,16,64 --modes physics --train-envs 32,256]
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p benchmarks/results
make venv >/dev/null
.venv/bin/python -m terranav_jax.benchmark --train \
  --json benchmarks/results/bench.json \
  --markdown benchmarks/results/bench.md \
  --plot benchmarks/results/bench.png "$@" | tee benchmarks/results/bench.log
