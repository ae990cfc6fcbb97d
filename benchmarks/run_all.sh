#!/usr/bin/env bash
# Runs every benchmark with its default settings (each prints its baseline measured in the same run).
# jemalloc is used when installed (steadier CPU training-step times); each script prints the allocator.
set -euo pipefail
cd "$(dirname "$0")/.."
JEMALLOC=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2
PRE=(); [ -f "$JEMALLOC" ] && PRE=(env LD_PRELOAD="$JEMALLOC")
for bench in bench_env bench_collect bench_convert bench_spil bench_control_loop; do
  echo "=================== $bench"
  "${PRE[@]}" python "benchmarks/$bench.py"
done
