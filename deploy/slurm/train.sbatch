#!/usr/bin/env bash
# Train the CNN on the merged dataset (one node, all its CPUs).
#
# Environment:
#   UUV_LAB         the uuv-lab binary (default: uuv-lab on PATH)
#   UUV_WORK        shared directory holding dataset/ (required)
#   UUV_TRAIN_OUT   output folder (default $UUV_WORK/train)
#   UUV_TRAIN_ARGS  further `uuv-lab train` arguments (default: --iterations 4000 --batch 512)
#SBATCH --job-name=uuv-train
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --output=uuv-train-%j.out
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK to a shared output directory}"
UUV_LAB=${UUV_LAB:-uuv-lab}
cd "${UUV_REPO:-${SLURM_SUBMIT_DIR:-.}}"
# shellcheck disable=SC2086 # UUV_TRAIN_ARGS is a list of arguments
exec "$UUV_LAB" train --data "$UUV_WORK/dataset" --out "${UUV_TRAIN_OUT:-$UUV_WORK/train}" \
    ${UUV_TRAIN_ARGS:---iterations 4000 --batch 512}
