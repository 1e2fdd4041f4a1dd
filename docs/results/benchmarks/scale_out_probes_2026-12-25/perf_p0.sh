#!/bin/bash
# Probe: perf profile of both processes of a 2-process run, 15 s mid-training.
cd /work/main && . .venv/bin/activate
python -m benchmarks.scale_out --modes two_processes --rounds 1 --chunks 10 --json > /dev/null 2>&1 &
B=$!
sleep 85
for i in 0 1; do
  P=$(pgrep -f "experiments.run hill.*--process-id $i")
  perf record -g -p $P -o /tmp/perf_p$i.data -- sleep 15 > /dev/null 2>&1 &
done
wait %2 %3 2>/dev/null; sleep 16
wait $B
for i in 0 1; do echo "=== process $i"; perf report -i /tmp/perf_p$i.data --no-children --sort comm,dso --stdio 2>/dev/null | grep -v "^#" | grep -v "^$" | head -14; done
