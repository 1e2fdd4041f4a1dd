# flat_mixed's well-posedness rows (issue 17), 1,000 episodes each, seed 0, with the project's own command;
# results appended to $O (kept as docs/results/mixed_flat/wellposed_1000.jsonl)
. /work/main/.venv/bin/activate
cd /work/main
O=${O:-/work/runs/i17/flat_mixed_wellposed.jsonl}
run() { echo "$(date +%H:%M) $*"; python -m experiments.evaluate flat_mixed --episodes 1000 --json "$@" 2>>/work/runs/i17/flat_mixed_wp.err | grep '^{' >> $O; }
run --policy groups --k 4
run --policy blob
run --policy stay
run --policy k1_centroid
run --policy all_centroid
run --policy groups --k 4 --decomposition kmeans_features
run --policy groups --k 3
echo done
