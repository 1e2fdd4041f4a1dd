#!/bin/sh
# Issue 17's pilot on crossfire (2026-12-24, AMD EPYC, alone but for report rebuilds in its first
# minute): one seed of feature K-means at K-means' pick in issue 14's hill grid, to choose the
# budget B of the comparison (docs/mixed.md). From the repository root; the run directory lives
# outside the work tree and its result files were copied here with `experiments.archive`.
python -m experiments.run crossfire --decomposition kmeans_features --k 4 --total-steps 1.5e6 \
  --set lr=0.001 --set ent_coef=0.001 --mode-check-every 5 --mode-check-episodes 200 \
  --out /work/runs/i17/pilot_kmeans_features_k4_s0
