#!/bin/sh
# The reproduction runs behind docs/results.md, in priority order, from the repository root.
# Then: python -m experiments.report $OUT/hill $OUT/flat $OUT/defense --out docs
OUT=${OUT:-sweeps}
COMMON="--seeds 3 --battles 64 --eval-episodes 200 --scripted-episodes 1000 --updates-per-chunk 3"
python -m experiments.sweep hill --k 4 --independent --grid $COMMON --total-steps 4e4 --out $OUT/hill > $OUT/hill.log 2>&1
python -m experiments.sweep flat --k 4 --independent --grid $COMMON --total-steps 4e4 --out $OUT/flat > $OUT/flat.log 2>&1
python -m experiments.sweep defense --k 2 4 --independent --grid $COMMON --total-steps 8e4 --out $OUT/defense > $OUT/defense.log 2>&1
