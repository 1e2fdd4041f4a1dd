#!/bin/sh
# Issue 18's learning comparison: episodes to 80 % for K-means k = 4 and the independent agent at one
# budget (1M decisions), 3 seeds each: at 90 and 180 on flat scaled with the army, at 15 on flat's own
# geometry with the armies thinned, the nearly well-posed choice there (docs/scaling.md, "Is flat
# well posed at each N?"); the independent agent at 15 and 90 only. N = 45 is issue 14's comparison
# (docs/results/i14/flat). From the repository root, one step at a time, each resumable:
#
#   sh docs/results/i18/learning.sh n15       # flat's own geometry, 15 v 15 (the armies thinned)
#   sh docs/results/i18/learning.sh n90       # flat_x1.41421, 90 v 90, K-means
#   sh docs/results/i18/learning.sh n180      # flat_x2, 180 v 180, K-means
#   sh docs/results/i18/learning.sh n90_ind   # flat_x1.41421, the independent agent (about 1.7 h a seed)
#
# Every run goes through issue 14's `run.sh budget` (its picks, its mode checks, its kept files);
# the run directories live under $RUNS, outside the work tree, and each run's small files are kept
# under docs/results/i18/ as it ends: commit them then. Set SEEDS to run fewer seeds at a sitting.
set -eu
export RUNS=${RUNS:-/work/runs/i18} TUNE=${TUNE:-docs/results/i14/tune_hill}
export SEEDS=${SEEDS:-"0 1 2"}
K=${KEEP:-docs/results/i18}        # where the small files are kept (set it when running from a worktree)
B=1e6
case "${1:-}" in
  # at 15 the length-scaled map is won by no plan found, so the thinned one is used: flat's map with
  # 15 a side, its own directory so that its page is not mixed with the 45-a-side runs
  n15) RUNS=$RUNS/thin15 KEEP=$K/thin15 EXTRA="--set env.sim.n_allies=15 --set env.sim.n_enemies=15" \
         sh docs/results/i14/run.sh budget flat $B kmeans_k4 independent ;;
  n90) KEEP=$K sh docs/results/i14/run.sh budget flat_x1.41421 $B kmeans_k4 ;;
  n180) KEEP=$K sh docs/results/i14/run.sh budget flat_x2 $B kmeans_k4 ;;
  n90_ind) KEEP=$K sh docs/results/i14/run.sh budget flat_x1.41421 $B independent ;;
  *) echo "usage: sh docs/results/i18/learning.sh n15|n90|n180|n90_ind" >&2; exit 2 ;;
esac
