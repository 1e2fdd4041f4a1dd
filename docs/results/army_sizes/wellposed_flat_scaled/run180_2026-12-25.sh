#!/bin/sh
# issue 18: the rest of flat_x2's (180 v 180) well-posedness row, 100 episodes a policy (2026-12-25)
cd /work/main && . .venv/bin/activate
O=/work/runs/i18/wellposed/rows180_2026-12-25.jsonl
for p in all_centroid blob k1_centroid stay; do
  echo "$p start $(date -u +%T)" >> /work/runs/i18/wellposed/run180.log
  python -m experiments.evaluate flat_x2 --policy $p --episodes 100 --json 2>/dev/null | tail -1 >> $O
  echo "$p done $(date -u +%T)" >> /work/runs/i18/wellposed/run180.log
done
