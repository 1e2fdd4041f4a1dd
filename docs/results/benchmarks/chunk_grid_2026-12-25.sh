#!/bin/sh
# Battles per cache chunk against army size (issue 15/18): the tick of the scripted blob on one
# device, each configuration in a fresh process, two rounds (the second in reversed order).
# From the repository root: sh docs/results/benchmarks/chunk_grid_2026-12-25.sh > OUT.jsonl
set -u
configs="flat_x2:32:32 flat_x2:32:16 flat_x2:32:8 flat_x2:32:4
flat_x1.41421:128:128 flat_x1.41421:128:64 flat_x1.41421:128:32 flat_x1.41421:128:16
hill:128:128 hill:128:64 flat:256:256 flat:256:128 flat:256:64"
one() {
  m=${1%%:*}; rest=${1#*:}; b=${rest%%:*}; c=${rest#*:}
  python -m benchmarks.env_throughput --maps "$m" --batches "$b" --devices 1 --chunk "$c" --ticks 80 \
    --repeats 3 --json 2>/dev/null | tail -n 1
}
for cfg in $configs; do one "$cfg"; done
for cfg in $(echo $configs | tr ' ' '\n' | tac); do one "$cfg"; done
