#!/usr/bin/env bash
# Full benchmark, written to benchmarks/results/. Usage: benchmarks/run.sh [extra args]
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p benchmarks/results
make venv >/dev/null
.venv/bin/python -m terranav_jax.benchmark --json benchmarks/results/bench.json \
  --plot benchmarks/results/bench.png "$@" | tee benchmarks/results/bench.md
