#!/bin/sh
# The trainer's rollout in cache chunks (train.step_battles) against the code before it, on flat
# scaled to 90 v 90 (256 battles: 128 a device, stepped 32 at a time after) and 180 v 180 (64
# battles: 32 a device, 8 at a time after), fast preset, K-means k = 4, 2 devices; fresh processes,
# two rounds, the second in reversed order. BEFORE and AFTER are worktrees of the two commits.
# sh docs/results/benchmarks/train_chunk_ab_2026-12-25.sh BEFORE AFTER > OUT.jsonl
set -u
before=$1; after=$2
one() {  # TREE LABEL MAP BATTLES
  (cd "$1" && python -m benchmarks.train_throughput --map "$3" --presets fast --ks 4 --battles "$4" \
    --repeats 3 --json 2>/dev/null | tail -n 1 | sed "s/^{/{\"code\": \"$2\", /")
}
for cfg in "flat_x1.41421 256" "flat_x2 64"; do
  set -- $cfg
  one "$before" before "$1" "$2"; one "$after" after "$1" "$2"
done
for cfg in "flat_x2 64" "flat_x1.41421 256"; do
  set -- $cfg
  one "$after" after "$1" "$2"; one "$before" before "$1" "$2"
done
