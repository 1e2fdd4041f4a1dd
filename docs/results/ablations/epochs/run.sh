#!/bin/sh
# Issue 15: two PPO epochs instead of four, by issue 13's ablation protocol. Two epochs take about a
# third of the update's time away (1.41x the decisions/s on hill k = 4, 1.63x for the independent
# agent: docs/performance.md, "The tool for that step"), but they change what is learned, so they
# pay only if the learner needs no more than about 1.4x the decisions. From the repository root:
#
#   sh docs/results/ablations/epochs/run.sh hill          # 3 seeds vmapped, 400k decisions each
#   sh docs/results/ablations/epochs/run.sh flat 1e6      # the same on flat, 1M decisions
#
# Each map runs the default (4 epochs) first and then 2 epochs, one after the other on an otherwise
# idle machine, everything else at today's defaults (so each run stops early by the default rule),
# with mode checks of 200 battles every 5 chunks and 1,000 evaluation battles a seed at the end.
# Run directories live under $RUNS, outside the work tree; each run's small files are kept under
# docs/results/ablations/epochs/ as it ends (commit them then). An unfinished run resumes.
set -eu
RUNS=${RUNS:-/work/runs/i15}
KEEP=${KEEP:-docs/results/ablations/epochs}
MAP=${1:?usage: sh docs/results/ablations/epochs/run.sh MAP [DECISIONS]}
TOTAL=${2:-4e5}
for E in ${EPOCHS:-4 2}; do
  name=${MAP}_epochs$E
  if [ -f "$KEEP/$name/eval.json" ]; then echo "$name: finished earlier"; continue; fi
  resume=""; if [ -f "$RUNS/$name/config.json" ]; then resume="--resume"; fi
  echo "$name: $(date +%H:%M) training $TOTAL decisions a seed $resume"
  python -m experiments.run "$MAP" --seeds 3 --total-steps "$TOTAL" --no-gif --eval-episodes 1000 \
    --mode-check-every 5 --mode-check-episodes 200 --set n_epochs="$E" --out "$RUNS/$name" $resume \
    > "$RUNS/$name.log" 2>&1
  python -m experiments.archive "$RUNS/$name" "$KEEP/$name"
  echo "$name: $(date +%H:%M) done"
done
