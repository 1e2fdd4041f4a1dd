. /work/main/.venv/bin/activate
cd /work/main
O=/work/runs/i17/crossfire_wellposed.jsonl
run() { echo "$(date +%H:%M) $*"; python -m experiments.evaluate crossfire --episodes 1000 --json "$@" 2>>/work/runs/i17/crossfire_wp.err | grep '^{' >> $O; }
run --policy groups --k 2
run --policy groups --k 2 --decomposition kmeans
run --policy blob
run --policy stay
run --policy k1_centroid
run --policy all_centroid
run --policy groups --k 4
run --policy groups --k 4 --decomposition kmeans
echo done
