#!/bin/sh
# masking cost (issue 18): 7962863 (live_* masks) against its parent, fresh processes, alternated
. /work/main/.venv/bin/activate
OUT=/work/scratch/mask_ab/rows.jsonl
for r in 1 2 3; do
  for c in a b; do
    [ $r = 2 ] && c=$(echo $c | tr ab ba)
    for mode in "" "--decision"; do
      (cd /tmp/wt_$c && python -m benchmarks.env_throughput --maps flat --batches 256 --repeats 3 --json $mode 2>/dev/null | sed "s/^{/{\"code\": \"$c\", \"round\": $r, \"mode\": \"$mode\", /" >> $OUT)
    done
  done
done
