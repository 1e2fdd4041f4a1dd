#!/bin/sh
# issue 18: is flat scaled with the army well posed? 200 episodes per row (2026-12-18 evening)
cd /work/main && . .venv/bin/activate
O=/work/runs/i18/wellposed/rows.jsonl
for m in flat_x1.41421 flat_x2 flat_x0.57735; do
  for p in groups all_centroid k1_centroid stay; do
    k=""; [ $p = groups ] && k="--k 4"
    python -m experiments.evaluate $m --policy $p $k --episodes 200 --json 2>/dev/null | tail -1 >> $O
  done
  python -m experiments.evaluate $m --policy blob --episodes 200 --json 2>/dev/null | tail -1 >> $O
done
echo done >> /work/runs/i18/wellposed/status
