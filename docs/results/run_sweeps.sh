#!/bin/sh
# the reproduction runs of docs/results.md, in priority order
cd /work/main
PY=/work/venv/bin/python
COMMON="--seeds 3 --battles 128 --eval-episodes 200 --scripted-episodes 1000"
$PY -m experiments.sweep hill --k 4 --independent --grid $COMMON --total-steps 6e4 --updates-per-chunk 2 --out /work/sweeps/hill > /work/sweeps/hill.log 2>&1
$PY -m experiments.sweep flat --k 4 --independent --grid $COMMON --total-steps 6e4 --updates-per-chunk 2 --out /work/sweeps/flat > /work/sweeps/flat.log 2>&1
$PY -m experiments.sweep defense --k 1 2 4 8 --independent --grid $COMMON --total-steps 1.5e5 --updates-per-chunk 3 --out /work/sweeps/defense > /work/sweeps/defense.log 2>&1
