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
#
# Everything is seeded: the same commit gives the same dataset and the same weights (for the
# same trainer thread count). Work files go to $WORK (default target/train-$NAME, e.g.
# target/train-static or target/train-dynamic).
set -euo pipefail
cd "$(dirname "$0")/.."

SCALE=session
NAME=static
MAPS=(--obstacles 30)
for arg in "$@"; do
  case "$arg" in
    --paper) SCALE=paper ;;
    --dynamic) NAME=dynamic; MAPS=(--obstacles 60 --moving 30) ;;
    --motion)
      NAME=motion
      MAPS=(--obstacles 60 --moving 30 --moving-speed-mps 0,1,2,3,4.115555555555556
        --predicted-horizons-s 4,8,12,16 --expert-config config/expert/tracked.toml) ;;
    *) echo "usage: $0 [--paper] [--dynamic | --motion]" >&2; exit 2 ;;
  esac
done
if [[ $SCALE == paper && $NAME == static ]]; then
  NAME=paper-scale
elif [[ $SCALE == paper ]]; then
  NAME=$NAME-paper-scale
fi

if [[ $SCALE == paper ]]; then
  R0=400000; R1=200000; R2=200000; R3=200000   # 1,000,000 samples in total
  STUDENT_IT=2000; STUDENT_BATCH=1000
  FINAL_IT=10000; FINAL_BATCH=5000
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
WORK=${WORK:-target/train-$NAME}

cargo build --release -p uuv-lab
rm -rf "$WORK"
mkdir -p "$WORK"
# Run a private copy, so a rebuild in the tree cannot swap the binary mid-pipeline.
cp target/release/uuv-lab "$WORK/uuv-lab"
LAB="$WORK/uuv-lab"
start=$(date +%s)

# Round 0: the expert drives and labels.
$LAB dataset --out "$WORK/data" --samples $R0 --seed $SEED "${MAPS[@]}"
$LAB train --data "$WORK/data" --out "$WORK/student0" --iterations $STUDENT_IT --batch $STUDENT_BATCH
# Round 1: the first student drives (the expert takes half of the decisions), the expert labels.
$LAB dataset --out "$WORK/data" --samples $R1 --seed $SEED "${MAPS[@]}" \
  --model "$WORK/student0/model.safetensors" --beta 0.5
$LAB train --data "$WORK/data" --out "$WORK/student1" --iterations $STUDENT_IT --batch $STUDENT_BATCH
# Round 2: the second student drives (the expert takes one decision in five).
$LAB dataset --out "$WORK/data" --samples $R2 --seed $SEED "${MAPS[@]}" \
  --model "$WORK/student1/model.safetensors" --beta 0.2
$LAB train --data "$WORK/data" --out "$WORK/student2" --iterations $STUDENT_IT --batch $STUDENT_BATCH
# Round 3: the third student drives (the expert takes one decision in ten).
$LAB dataset --out "$WORK/data" --samples $R3 --seed $SEED "${MAPS[@]}" \
  --model "$WORK/student2/model.safetensors" --beta 0.1
# The final model, on all four rounds.
$LAB train --data "$WORK/data" --out "$WORK/final" --iterations $FINAL_IT --batch $FINAL_BATCH

end=$(date +%s)
if [[ $NAME == dynamic ]]; then
  echo "study model: $WORK/final/model.safetensors ($(stat -c %s "$WORK/final/model.safetensors") bytes), pipeline $((end - start)) s"
  exit 0
fi
cp "$WORK/final/model.safetensors" "models/$NAME.safetensors"
cp "$WORK/final/training.csv" "models/$NAME-training.csv"
cp "$WORK/final/training.png" "models/$NAME-training.png"
{
  echo "{"
  echo "  \"script\": \"scripts/train-default.sh${*:+ $*}\","
  echo "  \"scale\": \"$SCALE\","
  echo "  \"git\": \"$(git describe --always --dirty 2>/dev/null || echo unknown)\","
  echo "  \"wall_s\": $((end - start)),"
  echo "  \"dataset_manifest\": $(cat "$WORK/data/manifest.json"),"
  echo "  \"train_config\": $(cat "$WORK/final/train-config.json"),"
  echo "  \"train_summary\": $(cat "$WORK/final/train-summary.json")"
  echo "}"
} > "models/$NAME-provenance.json"
echo "models/$NAME.safetensors: $(stat -c %s "models/$NAME.safetensors") bytes, pipeline $((end - start)) s"
