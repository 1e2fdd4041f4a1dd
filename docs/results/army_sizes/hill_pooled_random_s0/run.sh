#!/bin/sh
# Issue 18: one policy trained on random army sizes, then evaluated at other sizes by one command
# each, as hill_pooled_s0 (trained at 45 v 48 only) was. From the repository root:
#   sh docs/results/army_sizes/hill_pooled_random_s0/run.sh
# The run directory lives outside the work tree ($R); its small files are copied here.
set -u
R=${R:-/work/runs/i18/hill_pooled_random_s0}
K=docs/results/army_sizes/hill_pooled_random_s0
if [ ! -f "$R/eval.json" ]; then
  resume=""; if [ -f "$R/config.json" ]; then resume="--resume"; fi
  # each episode starts 36-45 allies and 36-48 enemies alive, in hill's arrays of 45 and 48
  python -m experiments.run hill --seed 0 --out "$R" $resume --no-gif --total-steps 1e6 \
    --set critic_units=pooled --set env.sim.live_allies=36-45 --set env.sim.live_enemies=36-48 > "$R.log" 2>&1
fi
python -m experiments.archive "$R" "$K"
# every evaluation fixes both live counts (the run's own draw 36-45 and 36-48 otherwise); the
# larger maps take their own armies, all alive
for s in "env.sim.live_allies=45 env.sim.live_enemies=48" "env.sim.live_allies=45 env.sim.live_enemies=44" \
         "env.sim.live_allies=45 env.sim.live_enemies=40" "env.sim.live_allies=45 env.sim.live_enemies=36" \
         "env.sim.live_allies=40 env.sim.live_enemies=48" "env.sim.live_allies=36 env.sim.live_enemies=48" \
         "env.sim.live_allies=40 env.sim.live_enemies=40" "env.sim.live_allies=36 env.sim.live_enemies=36" \
         "env.sim.map_scale=1.1 env.sim.live_allies=None env.sim.live_enemies=None" \
         "env.sim.map_scale=1.2 env.sim.live_allies=None env.sim.live_enemies=None"; do
  name=$(echo "$s" | sed 's/env\.sim\.//g' | tr ' .=' '___')
  if [ -f "$K/eval_$name.json" ]; then continue; fi
  args=""; for a in $s; do args="$args --set $a"; done
  echo "$(date -u +%H:%M) $s"
  python -m experiments.evaluate "$R" --episodes 1000 --json $args > "$K/eval_$name.json" 2> "$R/eval_$name.log" \
    || { echo "failed: $s"; rm -f "$K/eval_$name.json"; }
done
echo done
