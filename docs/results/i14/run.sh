#!/bin/sh
# Issue 14's runs (docs/results/plan_issue14.md), one step at a time, from the repository root:
#
#   sh docs/results/i14/run.sh tune_hill    # step 1: the tuning grid on hill
#   sh docs/results/i14/run.sh hill         # step 2: every configuration to convergence, at its pick
#   sh docs/results/i14/run.sh flat         # step 3
#   sh docs/results/i14/run.sh defense      # step 4
#   sh docs/results/i14/run.sh ksweep [MAP...]  # step 5: k = 1, 2, 3, 4, 6, 8 on every map (or MAPs)
#   sh docs/results/i14/run.sh lanes        # step 6: defense's behaviour
#   sh docs/results/i14/run.sh report       # docs/results.md from what is kept
#   sh docs/results/i14/run.sh compare MAP CONFIG...   # what hill/flat/defense do, for any map
#   sh docs/results/i14/run.sh budget MAP DECISIONS CONFIG...   # every configuration at one budget
#   sh docs/results/i14/run.sh carry MAP RUN   # an unfinished run packed for the next machine
#   sh docs/results/i14/run.sh uncarry MAP RUN # and unpacked by hand (`one` does it by itself)
#
# CONFIG is DECOMPOSITION_kK (kmeans_k4, kmeans_features_k2, army_grid_k4, ...) or independent;
# each runs at its decomposition's pick in the hill grid ($TUNE, default $KEEP/tune_hill): the
# independent agent at its own, every group-level decomposition at K-means'. `budget` is issue 17's
# experiment (item 5): the same decisions for every configuration, the independent agent included,
# where `compare` is issue 14's protocol (the clustered seeds to convergence, then the independent
# agent to 3x their median episodes to 80 %); a run may still stop early as solved.
#
# The run directories live under $RUNS (default /work/runs/i14), outside the work tree. Each run's
# result files (no checkpoints) are copied to docs/results/i14/ as soon as it ends
# (experiments.archive); commit them then. A step first restores what is kept, so on a new machine
# it goes on where it stopped: finished runs are skipped, an unfinished one resumes from its last
# checkpoint if its directory survived and starts again if not.
#
# A run longer than what is left of a session (the independent agent's seeds, 2-3 hours each) is
# carried instead: stop it (kill the job, as the session's end would), `run.sh carry MAP RUN`
# packs its directory with only its newest latest checkpoint and its best (about 7 MB) into
# $CARRY/MAP/RUN.tar.gz, and you commit that. On any machine the next `one` of that run unpacks it
# when its directory is missing, resumes from it, and deletes the pack once the run is kept.
set -eu
RUNS=${RUNS:-/work/runs/i14}
KEEP=${KEEP:-docs/results/i14}
TUNE=${TUNE:-$KEEP/tune_hill}       # the tuning grid whose picks every run takes
EXTRA=${EXTRA:-}                     # more flags for every run (the tests: a tiny smoke budget)
CARRY=${CARRY:-$KEEP/carry}          # unfinished runs packed for a later session (`carry`)
# every 5 chunks each seed's policy by the mode plays 200 fresh battles (mode_checks.csv), so that
# episodes to 80 % can be read by the mode too (the open question in docs/results/plan_issue14.md)
MODE_CHECK=${MODE_CHECK:-"--mode-check-every 5 --mode-check-episodes 200"}
SEEDS=${SEEDS:-"0 1 2 3 4"}          # clustered configurations
IND_SEEDS=${IND_SEEDS:-"0 1 2"}      # the independent agent (the issue allows 3 where 5 do not fit)
IND_MAX_DECISIONS=${IND_MAX_DECISIONS:-1e6}
# the independent agent's episode budget; by default 3x the clustered median episodes to 80 %,
# read from the map's seeds.csv (pin it when seeds are added after the first independent seed ran)
IND_MAX_EPISODES=${IND_MAX_EPISODES:-}

keep() { python -m experiments.archive "$RUNS/$1" "$KEEP/$1"; }
# (never over a file already there: a run that went on after it was kept has newer files)
restore() { if [ -d "$KEEP/$1" ]; then python -m experiments.archive "$KEEP/$1" "$RUNS/$1" --keep-existing; fi; }

newest() { ls "$1" | grep -E '^[0-9]+$' | sort -n | tail -n 1; }  # DIR: its highest numbered entry

carry() {  # MAP RUN: pack a stopped run's directory, its newest latest checkpoint and its best only
  d=$RUNS/$1/$2
  if [ ! -f "$d/config.json" ]; then echo "run.sh carry: no run directory at $d (no config.json)" >&2; exit 2; fi
  if pgrep -f -- "--out $d( |\$)" > /dev/null; then
    echo "run.sh carry: $d is still training; stop it first (its checkpoints are being written)" >&2; exit 2
  fi
  stage=$(mktemp -d); cp -a "$d" "$stage/$2"
  # orbax's unfinished writes have non-numeric names; resumes need one latest step and the best
  for m in latest best; do
    c=$stage/$2/checkpoints/$m
    if [ -d "$c" ]; then
      n=$(newest "$c")
      for e in $(ls "$c"); do if [ "$e" != "$n" ]; then rm -rf "${c:?}/$e"; fi; done
    fi
  done
  if [ -z "$(ls "$stage/$2/checkpoints/latest" 2>/dev/null)" ]; then
    rm -rf "$stage"; echo "run.sh carry: $d has no complete checkpoint to resume from" >&2; exit 2
  fi
  mkdir -p "$CARRY/$1"
  tar -czf "$CARRY/$1/$2.tar.gz.part" -C "$stage" "$2" && mv "$CARRY/$1/$2.tar.gz.part" "$CARRY/$1/$2.tar.gz"
  rm -rf "$stage"
  echo "$CARRY/$1/$2.tar.gz: $(du -h "$CARRY/$1/$2.tar.gz" | cut -f1), from update $(newest "$d/checkpoints/latest"); commit it"
}

uncarry() {  # MAP RUN: a carried run's directory back, where it is missing
  if [ -f "$CARRY/$1/$2.tar.gz" ] && [ ! -f "$RUNS/$1/$2/config.json" ]; then
    mkdir -p "$RUNS/$1"; rm -rf "${RUNS:?}/$1/$2"; tar -xzf "$CARRY/$1/$2.tar.gz" -C "$RUNS/$1"
    echo "$1 $2: unpacked from $CARRY/$1/$2.tar.gz"
  fi
}

pick() {  # the --set flags of a decomposition's pick in the hill grid
  python - "$TUNE/tune.json" "$1" <<'PY'
import json, sys
grid = json.load(open(sys.argv[1]))
done = len({r["trial"] for r in grid["rows"] if r["decomposition"] == sys.argv[2]})
if done < grid["trials_asked"] or sys.argv[2] not in grid["picks"]:
    sys.exit(f"{sys.argv[1]}: {done} of {grid['trials_asked']} trials finished for {sys.argv[2]}, "
             f"so its pick is not final: finish step 1 (tune_hill) first")
p = grid["picks"][sys.argv[2]]
print(f"--set lr={p['lr']} --set ent_coef={p['ent_coef']}")
PY
}

one() {  # MAP CONFIG SEED ARGS...: one seed of one configuration, by the map's default command
  map=$1; name=${2}_s$3; seed=$3; shift 3
  if [ -f "$KEEP/$map/$name/eval.json" ]; then echo "$map $name: finished earlier"; return 0; fi
  mkdir -p "$RUNS/$map"
  uncarry "$map" "$name"
  resume=""; if [ -f "$RUNS/$map/$name/config.json" ]; then resume="--resume"; fi
  echo "$map $name: $(date -u +%H:%M) training $*"
  python -m experiments.run "$map" --seed "$seed" --out "$RUNS/$map/$name" $resume --no-gif $MODE_CHECK "$@" $EXTRA \
    > "$RUNS/$map/$name.log" 2>&1
  keep "$map/$name"
  if [ -f "$CARRY/$map/$name.tar.gz" ]; then rm "$CARRY/$map/$name.tar.gz"; echo "$map $name: kept; commit the removal of its carried pack"; fi
}

ind_budget() {  # MAP: 3x the clustered configurations' median episodes to 80 % (experiments.compare)
  python - "$KEEP/$1" <<'PY'
import csv, statistics, sys
with open(sys.argv[1] + "/compare/seeds.csv") as f:
    eps = [float(r["episodes_to_80"]) for r in csv.DictReader(f) if r["decomposition"] != "independent"]
print(max(1, int(3 * statistics.median(eps))))
PY
}

comparison() {  # MAP CLUSTERED...: the clustered seeds, then the independent agent, then the page
  map=$1; shift
  restore "$map"
  checked "$@"  # (the independent agent's pick is read only when its turn comes)
  for cfg in "$@"; do
    f=$(flags "$cfg")
    for s in $SEEDS; do one "$map" "$cfg" "$s" $f; done
  done
  python -m experiments.compare "$KEEP/$map" --out "$KEEP/$map/compare"
  budget=${IND_MAX_EPISODES:-$(ind_budget "$map")}; f=$(flags independent)
  for s in $IND_SEEDS; do
    one "$map" independent "$s" --total-steps "$IND_MAX_DECISIONS" --max-episodes "$budget" $f
  done
  python -m experiments.compare "$KEEP/$map" --out "$KEEP/$map/compare"
}

flags() {  # CONFIG: the decomposition, k and pick flags of one configuration
  case $1 in
    independent) p=$(pick independent) || exit 1; echo "--decomposition independent $p" ;;
    *_k*) p=$(pick kmeans) || exit 1; echo "--decomposition ${1%_k*} --k ${1##*_k} $p" ;;
    *) echo "run.sh: configuration '$1' is neither DECOMPOSITION_kK nor independent" >&2; exit 2 ;;
  esac
}

checked() {  # CONFIG...: every name and pick readable, before anything trains
  for cfg in "$@"; do flags "$cfg" > /dev/null; done
}

budget() {  # MAP DECISIONS CONFIG...: every configuration's seeds at one budget, then the page
  map=$1; steps=$2; shift 2
  restore "$map"
  checked "$@"
  for cfg in "$@"; do
    f=$(flags "$cfg")
    for s in $SEEDS; do one "$map" "$cfg" "$s" --total-steps "$steps" $f; done
  done
  python -m experiments.compare "$KEEP/$map" --out "$KEEP/$map/compare"
}

case "${1:-}" in
  tune_hill)
    restore tune_hill
    # one trial at a time, so that each one's files are kept as it ends
    for lr in 3e-4 1e-3; do for ent in 0.001 0.003 0.01; do
      python -m experiments.tune hill --lrs $lr --ent-coefs $ent --out "$RUNS/tune_hill"
      keep tune_hill
    done; done
    python -m experiments.tune hill --out "$RUNS/tune_hill" --report-only
    keep tune_hill ;;
  hill) comparison hill kmeans_k4 kmeans_k3 army_grid_k4 ;;
  flat) comparison flat kmeans_k4 army_grid_k4 ;;
  defense) comparison defense kmeans_k2 kmeans_k4 army_grid_k4 ;;
  compare) shift; comparison "$@" ;;
  budget) shift; budget "$@" ;;
  carry) if [ $# -ne 3 ]; then echo "usage: sh docs/results/i14/run.sh carry MAP RUN (e.g. carry hill independent_s1)" >&2; exit 2; fi
         carry "$2" "$3" ;;
  uncarry) if [ $# -ne 3 ]; then echo "usage: sh docs/results/i14/run.sh uncarry MAP RUN" >&2; exit 2; fi
           if [ ! -f "$CARRY/$2/$3.tar.gz" ]; then echo "run.sh uncarry: no pack at $CARRY/$2/$3.tar.gz" >&2; exit 2; fi
           if [ -f "$RUNS/$2/$3/config.json" ]; then echo "run.sh uncarry: $RUNS/$2/$3 exists; remove it first to take the pack's state" >&2; exit 2; fi
           uncarry "$2" "$3" ;;
  ksweep)
    # one map a sitting fits (about 1.4 h each): `ksweep flat` runs flat's only; a map's files are
    # kept when its sweep ends, and a stopped sweep resumes with its finished configurations skipped
    shift; maps=${*:-hill flat defense}
    for map in $maps; do
      case $map in hill|flat|defense) ;; *) echo "run.sh ksweep: map '$map' is not one of hill, flat, defense" >&2; exit 2 ;; esac
    done
    km=$(pick kmeans)  # (in the command line below a failed pick would go unnoticed)
    for map in $maps; do
      restore "ksweep_$map"
      resume=""; if [ -f "$RUNS/ksweep_$map/sweep.json" ]; then resume="--resume"; fi
      python -m experiments.sweep "$map" --k 1 2 3 4 6 8 --seeds 3 --total-steps 4e5 $km \
        --scripted-episodes 1000 --out "$RUNS/ksweep_$map" $resume
      keep "ksweep_$map"
    done ;;
  lanes)
    # every defense seed, grouped and independent, whose checkpoints are still here (run directories
    # do not survive a new machine, and their checkpoints are not kept); the seeds left out are named
    set --
    for c in kmeans_k2 kmeans_k4 army_grid_k4 independent; do
      for d in "$RUNS"/defense/"$c"_s*; do
        [ -d "$d" ] || continue  # not the runs' logs
        if [ -d "$d/checkpoints/latest" ]; then set -- "$@" "$d"; else echo "lanes: $d has no checkpoint, left out"; fi
      done
    done
    if [ $# -eq 0 ]; then echo "run.sh lanes: no defense run with a checkpoint under $RUNS/defense" >&2; exit 2; fi
    python -m experiments.lanes "$@" --episodes 300 --out "$RUNS/defense_lanes_i14"
    keep defense_lanes_i14 ;;
  report)
    set --
    for m in hill flat defense; do if [ -f "$KEEP/$m/compare/compare.md" ]; then set -- "$@" --compare "$KEEP/$m/compare"; fi; done
    for m in hill flat defense; do if [ -f "$KEEP/ksweep_$m/summary.csv" ]; then set -- "$@" "$KEEP/ksweep_$m"; fi; done
    if [ -f "$KEEP/defense_lanes_i14/lanes.json" ]; then set -- "$@" --lanes "$KEEP/defense_lanes_i14"; fi
    # the verdicts are hand-written from these runs: $KEEP/claims.md, not the older sweeps' page
    python -m experiments.report --tune "$KEEP/tune_hill" "$@" --claims "$KEEP/claims.md" --out docs ;;
  *) echo "usage: sh docs/results/i14/run.sh tune_hill|hill|flat|defense|ksweep [MAP...]|lanes|report|compare MAP CONFIG...|budget MAP DECISIONS CONFIG...|carry MAP RUN|uncarry MAP RUN" >&2
     exit 2 ;;
esac
