. /work/main/.venv/bin/activate
cd /work/main
R=/work/runs/i18/hill_pooled_s0
for s in env.sim.n_enemies=44 env.sim.n_enemies=40 env.sim.n_allies=40 env.sim.live_enemies=44 env.sim.live_enemies=40 env.sim.live_allies=40 env.sim.map_scale=1.1 env.sim.map_scale=1.2 "env.sim.n_allies=40 env.sim.n_enemies=40"; do
  name=$(echo "$s" | tr ' .=' '___')
  args=""; for a in $s; do args="$args --set $a"; done
  echo "$(date +%H:%M) $s"
  python -m experiments.evaluate $R --episodes 1000 --json $args > $R/eval_$name.json 2> $R/eval_$name.log || echo "failed: $s"
done
echo done
