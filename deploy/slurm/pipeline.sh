#!/usr/bin/env bash
# The training pipeline as dependent Slurm jobs, submitted from a login node:
#
#   dataset array (round 0, the expert drives) -> merge -> train -> evaluation array -> merge
#   -> report
#
#   UUV_WORK=/shared/uuv-run UUV_LAB=/shared/bin/uuv-lab deploy/slurm/pipeline.sh
#
# Environment (all optional but UUV_WORK):
#   UUV_WORK          shared output directory, visible from every node (required)
#   UUV_LAB           the uuv-lab binary on the shared file system (default: uuv-lab on PATH)
#   UUV_SHARDS        array tasks of the dataset and of the evaluation (default 8)
#   UUV_SAMPLES       samples of the round (default 100000)
#   UUV_DATASET_ARGS  further `uuv-lab dataset` arguments
#   UUV_TRAIN_ARGS    `uuv-lab train` arguments (default --iterations 4000 --batch 512)
#   UUV_EVAL_ARGS     the evaluation without --model (default: the paper's Table 1 with the CNN)
#   SBATCH_ARGS       extra sbatch options for every job (partition, account, time limits)
# Prints the job ids; the report lands in $UUV_WORK/REPORT.md.
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK to a shared output directory}"
here="$(cd "$(dirname "$0")" && pwd)"
shards=${UUV_SHARDS:-8}
export UUV_LAB=${UUV_LAB:-uuv-lab} UUV_WORK UUV_REPO=${UUV_REPO:-$(pwd)}
mkdir -p "$UUV_WORK/logs"
# shellcheck disable=SC2086 # SBATCH_ARGS is a list of options
sb() { sbatch --parsable --chdir="$UUV_REPO" --output="$UUV_WORK/logs/%x-%j.out" ${SBATCH_ARGS:-} "$@"; }
data=$(UUV_ROUND=0 sb --array="0-$((shards - 1))" "$here/dataset-array.sbatch")
merge_data=$(UUV_MERGE_IN="$UUV_WORK/dataset-shards/round0/shard-*" UUV_MERGE_OUT="$UUV_WORK/dataset" \
    sb --dependency="afterok:${data%%;*}" "$here/merge.sbatch")
train=$(sb --dependency="afterok:${merge_data%%;*}" "$here/train.sbatch")
model="${UUV_TRAIN_OUT:-$UUV_WORK/train}/model.safetensors"
eval_args="${UUV_EVAL_ARGS:---obstacles 30,50,80 --maps 300 --policy cnn} --model $model"
evals=$(UUV_EVAL_ARGS="$eval_args" sb --array="0-$((shards - 1))" \
    --dependency="afterok:${train%%;*}" "$here/eval-array.sbatch")
merge_eval=$(UUV_MERGE_IN="$UUV_WORK/eval-shards/shard-*" UUV_MERGE_OUT="$UUV_WORK/eval" \
    sb --dependency="afterok:${evals%%;*}" "$here/merge.sbatch")
report=$(sb --dependency="afterok:${merge_eval%%;*}" "$here/report.sbatch")
echo "dataset ${data%%;*} -> merge ${merge_data%%;*} -> train ${train%%;*} -> eval ${evals%%;*} -> merge ${merge_eval%%;*} -> report ${report%%;*}"
