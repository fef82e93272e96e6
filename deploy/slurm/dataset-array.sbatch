#!/usr/bin/env bash
# One shard of a DAgger round: submit as an array job, one task per shard.
#
#   UUV_WORK=/shared/run UUV_ROUND=1 UUV_MODEL=/shared/run/train/model.safetensors \
#       sbatch --array=0-7 deploy/slurm/dataset-array.sbatch
#
# Each task runs `uuv-lab dataset --shard auto --round $UUV_ROUND` into
# $UUV_WORK/dataset-shards/round<R>/shard-<task>; `uuv-lab merge --inputs ... --out
# $UUV_WORK/dataset` then appends the round to the dataset (deploy/slurm/merge.sbatch).
#
# Environment:
#   UUV_LAB           the uuv-lab binary (default: uuv-lab on PATH)
#   UUV_WORK          shared output directory (required)
#   UUV_ROUND         DAgger round (default 0: the expert drives)
#   UUV_SAMPLES       samples of the round (default 100000)
#   UUV_MODEL         student model for rounds > 0 (default: none, the expert drives)
#   UUV_BETA          probability that the expert drives a decision of a student round (default 0)
#   UUV_DATASET_ARGS  further `uuv-lab dataset` arguments (e.g. --seed 0 --obstacles 30)
#SBATCH --job-name=uuv-dataset
#SBATCH --cpus-per-task=1
#SBATCH --ntasks=1
#SBATCH --output=uuv-dataset-%A_%a.out
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK to a shared output directory}"
UUV_LAB=${UUV_LAB:-uuv-lab}
round=${UUV_ROUND:-0}
cd "${UUV_REPO:-${SLURM_SUBMIT_DIR:-.}}"
model=()
[ -n "${UUV_MODEL:-}" ] && model=(--model "$UUV_MODEL" --beta "${UUV_BETA:-0}")
out="$UUV_WORK/dataset-shards/round$round/shard-${SLURM_ARRAY_TASK_ID:?run this as an array job}"
# shellcheck disable=SC2086 # UUV_DATASET_ARGS is a list of arguments
exec "$UUV_LAB" dataset --out "$out" --samples "${UUV_SAMPLES:-100000}" --round "$round" \
    "${model[@]}" ${UUV_DATASET_ARGS:-} --shard auto --quiet
