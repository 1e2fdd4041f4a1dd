#!/bin/bash
# Probe: per-thread CPU of the two pinned processes of a 2-process run, 20 s mid-training.
cd /work/main && . .venv/bin/activate
python -m benchmarks.scale_out --modes two_processes --rounds 1 --chunks 10 --json > /work/runs/i15/threads_rate.json 2>/dev/null &
B=$!
sleep 80
snap() { for p in $(pgrep -f "experiments.run hill"); do for t in /proc/$p/task/*; do
  echo "$p/$(basename $t) $(cat $t/comm | tr ' ' _) $(awk '{print $14+$15}' $t/stat)"; done; done; }
snap > /tmp/th0; sleep 20; snap > /tmp/th1
python - <<'P'
a = {l.split()[0]: (l.split()[1], int(l.split()[2])) for l in open("/tmp/th0")}
rows = []
for l in open("/tmp/th1"):
    k, c, t = l.split(); t = int(t)
    if k in a and t - a[k][1] > 0:
        rows.append((t - a[k][1], k, c))
for d, k, c in sorted(rows, reverse=True)[:16]:
    print(f"{d:5d} ticks (of 2000 per core in 20 s)  {k}  {c}")
P
wait $B; cat /work/runs/i15/threads_rate.json
