#!/bin/bash
# Probe: what the busy non-XLA threads of process 0 of a 2-process run are doing (gdb stacks).
cd /work/main && . .venv/bin/activate
python -m benchmarks.scale_out --modes two_processes --rounds 1 --chunks 10 --json > /dev/null 2>&1 &
B=$!
sleep 80
P0=$(pgrep -f "experiments.run hill.*--process-id 0")
for t in /proc/$P0/task/*; do echo "$(basename $t) $(cat $t/comm) $(awk '{print $14+$15}' $t/stat)"; done | sort -k3 -n -r | head -6 > /tmp/busy0
cat /tmp/busy0
for i in 1 2 3 4 5; do
  gdb -p $P0 -batch -ex "thread apply all bt 12" 2>/dev/null > /tmp/gdb_$i.txt
  sleep 1.5
done
wait $B
