#!/usr/bin/env bash
# One shard of a sharded evaluation: submit as an array job, one task per shard.
#
#   sbatch --array=0-3 deploy/slurm/eval-array.sbatch
#
# Each task runs `uuv-lab eval ... --shard auto` (the shard is SLURM_ARRAY_TASK_ID of
# SLURM_ARRAY_TASK_COUNT) into $UUV_WORK/eval-shards/shard-<task>; join them afterwards with
#   uuv-lab merge --inputs $UUV_WORK/eval-shards/shard-* --out $UUV_WORK/eval
# (deploy/slurm/merge.sbatch as a dependent job does that).
#
# Environment (sbatch passes the submitting shell's environment by default):
#   UUV_LAB        the uuv-lab binary on the shared file system (default: uuv-lab on PATH)
#   UUV_WORK       shared output directory (required)
#   UUV_EVAL_ARGS  the evaluation, as for `uuv-lab eval` (default: the paper's Table 1 with
#                  the CNN: --obstacles 30,50,80 --maps 300 --policy cnn)
#   UUV_REPO       the repository checkout holding config/ and models/ (default: the
#                  submission directory)
#SBATCH --job-name=uuv-eval
#SBATCH --cpus-per-task=1
#SBATCH --ntasks=1
#SBATCH --output=uuv-eval-%A_%a.out
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK to a shared output directory}"
UUV_LAB=${UUV_LAB:-uuv-lab}
UUV_EVAL_ARGS=${UUV_EVAL_ARGS:---obstacles 30,50,80 --maps 300 --policy cnn}
cd "${UUV_REPO:-${SLURM_SUBMIT_DIR:-.}}"
out="$UUV_WORK/eval-shards/shard-${SLURM_ARRAY_TASK_ID:?run this as an array job (sbatch --array=0-N)}"
# shellcheck disable=SC2086 # UUV_EVAL_ARGS is a list of arguments
exec "$UUV_LAB" eval $UUV_EVAL_ARGS --shard auto --threads "${SLURM_CPUS_PER_TASK:-1}" --out "$out"
