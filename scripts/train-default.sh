#!/usr/bin/env bash
# Trains a shipped model models/$NAME.safetensors from scratch: an expert round and three
# DAgger rounds of imitation data on 30-obstacle learning maps, three intermediate students and
# the final training run, then copies the model, its loss log, its figure and its provenance
# into models/.
#
# It never chooses the default: models/default.safetensors is a link to the model that is best
# over the evaluation suite, chosen by `uuv-lab rank-suites` (docs/evaluation.md, "Which model
# is the default"); after training, run the model's suite (results/README.md), then
# `uuv-lab rank-suites`, and point the link at the best model if it changed
# (`uuv-lab rank-suites --check` fails until it does). This script never writes through the link.
#
#   scripts/train-default.sh            # models/static.*: the static-trained CNN at session
#                                       # scale, ~10 min on 2 cores (docs/training.md)
#   scripts/train-default.sh --paper    # models/paper-scale.*: the paper's scale, 1,000,000
#                                       # samples, batch 5000, 10,000 iterations (~40 min here)
#   scripts/train-default.sh --dynamic  # a study, not the shipped model: the same pipeline on
#                                       # maps with 60 obstacles of which 30 move at 8 kn; the
#                                       # model stays in target/train-dynamic/final/
#                                       # (docs/evaluation.md, "Dynamic maps")
#   scripts/train-default.sh --motion   # models/motion.*: the motion-aware CNN (predicted scans
#                                       # at 4/8/12/16 s, model format v2) on 60-obstacle maps
#                                       # whose 30 moving ones move at 0, 1, 2, 3 or 4.12 m/s
#                                       # (mixed per map), taught by the tracked expert
#                                       # (config/expert/tracked.toml; docs/evaluation.md)
#   scripts/train-default.sh --motion --paper  # models/motion-paper-scale.*: the same at the
#                                       # paper's scale (7966 s on the shared 2-core machine)
#   scripts/train-default.sh --spacetime [--paper]  # models/spacetime[-paper-scale].*: the
#                                       # motion-aware CNN taught by the speed-aware space-time
#                                       # teacher (config/expert/spacetime.toml; issue 26), same
#                                       # maps; its labels cost ~8.5 ms of CPU each (the tracked
#                                       # teacher's ~1 ms), so the paper scale is a multi-hour run
#   ... --resume                        # continue an interrupted run in $WORK where it stopped
#   ... --smoke                         # the same pipeline at a tiny size (a check of the script,
#                                       # a minute; the model stays in target/train-*-smoke/final/)
#
# Resumable: every round is generated in $SHARDS shards (`uuv-lab dataset --shard I/N`, merged
# with `uuv-lab merge` into exactly the round one process writes: docs/dataset-format.md), and
# each finished shard, merge and training run is kept. `--resume` reruns only what did not
# finish: an unfinished shard from its start, an unfinished training from its last checkpoint
# (bit for bit, `uuv-lab train --resume`), with the binary the run started with. Without
# `--resume` the run starts afresh and deletes $WORK first.
#
# Everything is seeded: the same commit gives the same dataset and the same weights (for the
# same trainer thread count). Work files go to $WORK (default target/train-$NAME, e.g.
# target/train-static or target/train-dynamic).
set -euo pipefail
# The whole script is one block, read before any of it runs: a long run keeps the script it
# started with even if the file is edited meanwhile (bash otherwise reads on as it goes).
{
cd "$(dirname "$0")/.."

SCALE=session
NAME=static
MAPS=(--obstacles 30)
RESUME=0
MOTION_MAPS=(--obstacles 60 --moving 30 --moving-speed-mps 0,1,2,3,4.115555555555556
  --predicted-horizons-s 4,8,12,16)
for arg in "$@"; do
  case "$arg" in
    --paper) SCALE=paper ;;
    --dynamic) NAME=dynamic; MAPS=(--obstacles 60 --moving 30) ;;
    --motion) NAME=motion; MAPS=("${MOTION_MAPS[@]}" --expert-config config/expert/tracked.toml) ;;
    --spacetime)
      NAME=spacetime; MAPS=("${MOTION_MAPS[@]}" --expert-config config/expert/spacetime.toml) ;;
    --resume) RESUME=1 ;;
    --smoke) SCALE=smoke ;;
    *) echo "usage: $0 [--paper | --smoke] [--dynamic | --motion | --spacetime] [--resume]" >&2; exit 2 ;;
  esac
done
if [[ $SCALE == paper && $NAME == static ]]; then
  NAME=paper-scale
elif [[ $SCALE == paper ]]; then
  NAME=$NAME-paper-scale
elif [[ $SCALE == smoke ]]; then
  NAME=$NAME-smoke
fi

if [[ $SCALE == paper ]]; then
  R0=400000; R1=200000; R2=200000; R3=200000   # 1,000,000 samples in total
  STUDENT_IT=2000; STUDENT_BATCH=1000
  FINAL_IT=10000; FINAL_BATCH=5000
elif [[ $SCALE == smoke ]]; then
  R0=1200; R1=600; R2=600; R3=600              # the pipeline's check: seconds, no model kept
  STUDENT_IT=20; STUDENT_BATCH=64
  FINAL_IT=40; FINAL_BATCH=64
else
  R0=120000; R1=100000; R2=100000; R3=100000   # 420,000 samples in total
  STUDENT_IT=1000; STUDENT_BATCH=256
  FINAL_IT=4000; FINAL_BATCH=512
fi
# models/default.* is the suite's choice (a link): never overwrite it, nor what it points to.
if [[ $NAME == default || -L models/$NAME.safetensors ]]; then
  echo "$0: refusing to write models/$NAME.* (models/default.safetensors is a link chosen by" \
    "uuv-lab rank-suites; cp would write through a link)" >&2
  exit 2
fi
SEED=0
SHARDS=${SHARDS:-8}
WORK=${WORK:-target/train-$NAME}
# What the run's outputs depend on; --resume refuses a $WORK started with other settings.
SETTINGS="name=$NAME scale=$SCALE shards=$SHARDS seed=$SEED maps=${MAPS[*]}"

if [[ $RESUME == 1 ]]; then
  if [[ ! -x $WORK/uuv-lab || ! -f $WORK/settings ]]; then
    echo "$0: --resume: $WORK holds no run to continue (no $WORK/uuv-lab or $WORK/settings)" >&2
    exit 2
  fi
  if [[ "$(cat "$WORK/settings")" != "$SETTINGS" ]]; then
    echo "$0: --resume: $WORK was started with other settings:" >&2
    echo "  theirs: $(cat "$WORK/settings")" >&2
    echo "  these:  $SETTINGS" >&2
    exit 2
  fi
  echo "resuming $WORK (binary and settings of the run's start)"
else
  cargo build --release -p uuv-lab
  rm -rf "$WORK"
  mkdir -p "$WORK/done"
  # Run a private copy, so a rebuild in the tree cannot swap the binary mid-pipeline.
  cp target/release/uuv-lab "$WORK/uuv-lab"
  echo "$SETTINGS" > "$WORK/settings"
  git describe --always --dirty 2>/dev/null > "$WORK/git" || echo unknown > "$WORK/git"
  echo "scripts/train-default.sh${*:+ $*}" > "$WORK/command"
fi
LAB="$WORK/uuv-lab"
mkdir -p "$WORK/done"
# The teacher's configuration as the run started: a copy in $WORK, so an edit of the file in
# the tree between the start and a --resume cannot change the labels half-way (the shards'
# fingerprints would refuse to merge anyway). Runs started before the copy existed use the
# file in the tree.
for i in "${!MAPS[@]}"; do
  if [[ ${MAPS[$i]} == --expert-config ]]; then
    j=$((i + 1))
    if [[ $RESUME == 0 ]]; then cp "${MAPS[$j]}" "$WORK/expert.toml"; fi
    if [[ -f $WORK/expert.toml ]]; then MAPS[j]=$WORK/expert.toml; fi
  fi
done
# Wall time of the whole pipeline, summed over resumed runs (a pause between runs not counted).
elapsed() { cat "$WORK/wall_s" 2>/dev/null || echo 0; }
session_start=$(date +%s)
session_base=$(elapsed)
tick() { echo $((session_base + $(date +%s) - session_start)) > "$WORK/wall_s"; }

# round R SAMPLES [--model M --beta B]: the round's shards, each skipped when finished, then
# the merge into $WORK/data (on a hard-linked copy swapped in whole, so an interrupted merge
# leaves the dataset as it was).
round() {
  local r=$1 n=$2; shift 2
  if [[ -f $WORK/done/round$r ]]; then echo "round $r: done"; return; fi
  local i dirs=()
  for ((i = 0; i < SHARDS; i++)); do
    local d=$WORK/rounds/r$r/shard-$i
    dirs+=("$d")
    if [[ -f $d/partial.json ]]; then continue; fi
    rm -rf "$d"
    echo "round $r: shard $((i + 1)) of $SHARDS"
    $LAB dataset --out "$d" --samples "$n" --seed $SEED "${MAPS[@]}" --shard "$i/$SHARDS" \
      --round "$r" "$@"
    tick
  done
  rm -rf "$WORK/data.next"
  if [[ -d $WORK/data ]]; then cp -al "$WORK/data" "$WORK/data.next"; fi
  $LAB merge --inputs "${dirs[@]}" --out "$WORK/data.next"
  rm -rf "$WORK/data.old"
  if [[ -d $WORK/data ]]; then mv "$WORK/data" "$WORK/data.old"; fi
  mv "$WORK/data.next" "$WORK/data"
  rm -rf "$WORK/data.old"
  touch "$WORK/done/round$r"
  tick
}

# train OUT ITERATIONS BATCH: a fresh run, or the continuation of an interrupted one.
train() {
  local out=$WORK/$1
  if [[ -f $WORK/done/$1 ]]; then echo "$1: done"; return; fi
  if [[ -f $out/checkpoint.safetensors && -f $out/train-config.json ]]; then
    echo "$1: resuming from its checkpoint"
    $LAB train --data "$WORK/data" --out "$out" --resume
  else
    rm -rf "$out"
    $LAB train --data "$WORK/data" --out "$out" --iterations "$2" --batch "$3"
  fi
  touch "$WORK/done/$1"
  tick
}

# Round 0: the expert drives and labels.
round 0 $R0
train student0 $STUDENT_IT $STUDENT_BATCH
# Round 1: the first student drives (the expert takes half of the decisions), the expert labels.
round 1 $R1 --model "$WORK/student0/model.safetensors" --beta 0.5
train student1 $STUDENT_IT $STUDENT_BATCH
# Round 2: the second student drives (the expert takes one decision in five).
round 2 $R2 --model "$WORK/student1/model.safetensors" --beta 0.2
train student2 $STUDENT_IT $STUDENT_BATCH
# Round 3: the third student drives (the expert takes one decision in ten).
round 3 $R3 --model "$WORK/student2/model.safetensors" --beta 0.1
# The final model, on all four rounds.
train final $FINAL_IT $FINAL_BATCH

wall=$(elapsed)
if [[ $NAME == dynamic || $SCALE == smoke ]]; then
  echo "study model: $WORK/final/model.safetensors ($(stat -c %s "$WORK/final/model.safetensors") bytes), pipeline $wall s"
  exit 0
fi
cp "$WORK/final/model.safetensors" "models/$NAME.safetensors"
cp "$WORK/final/training.csv" "models/$NAME-training.csv"
cp "$WORK/final/training.png" "models/$NAME-training.png"
{
  echo "{"
  echo "  \"script\": \"$(cat "$WORK/command")\","
  echo "  \"scale\": \"$SCALE\","
  echo "  \"git\": \"$(cat "$WORK/git")\","
  echo "  \"wall_s\": $wall,"
  echo "  \"dataset_manifest\": $(cat "$WORK/data/manifest.json"),"
  echo "  \"train_config\": $(cat "$WORK/final/train-config.json"),"
  echo "  \"train_summary\": $(cat "$WORK/final/train-summary.json")"
  echo "}"
} > "models/$NAME-provenance.json"
echo "models/$NAME.safetensors: $(stat -c %s "models/$NAME.safetensors") bytes, pipeline $wall s"
exit 0
}
