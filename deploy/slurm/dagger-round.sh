#!/usr/bin/env bash
# One sharded DAgger round as dependent Slurm jobs: the student of UUV_MODEL drives round
# UUV_ROUND over UUV_SHARDS array tasks, then the round is merged into $UUV_WORK/dataset
# (which must hold rounds 0..UUV_ROUND-1) and the student is retrained into
# $UUV_WORK/train-r<ROUND>.
#
#   UUV_WORK=/shared/uuv-run UUV_ROUND=1 UUV_MODEL=/shared/uuv-run/train/model.safetensors \
#       deploy/slurm/dagger-round.sh
#
# Environment: as deploy/slurm/pipeline.sh, plus UUV_ROUND (required, >= 1), UUV_MODEL
# (required) and UUV_BETA (default 0).
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK}" "${UUV_ROUND:?set UUV_ROUND (>= 1)}" "${UUV_MODEL:?set UUV_MODEL}"
here="$(cd "$(dirname "$0")" && pwd)"
shards=${UUV_SHARDS:-8}
export UUV_LAB=${UUV_LAB:-uuv-lab} UUV_WORK UUV_ROUND UUV_MODEL UUV_REPO=${UUV_REPO:-$(pwd)}
mkdir -p "$UUV_WORK/logs"
# shellcheck disable=SC2086 # SBATCH_ARGS is a list of options
sb() { sbatch --parsable --chdir="$UUV_REPO" --output="$UUV_WORK/logs/%x-%j.out" ${SBATCH_ARGS:-} "$@"; }
data=$(sb --array="0-$((shards - 1))" "$here/dataset-array.sbatch")
merge=$(UUV_MERGE_IN="$UUV_WORK/dataset-shards/round$UUV_ROUND/shard-*" UUV_MERGE_OUT="$UUV_WORK/dataset" \
    sb --dependency="afterok:${data%%;*}" "$here/merge.sbatch")
train=$(UUV_TRAIN_OUT="$UUV_WORK/train-r$UUV_ROUND" sb --dependency="afterok:${merge%%;*}" "$here/train.sbatch")
echo "round $UUV_ROUND: dataset ${data%%;*} -> merge ${merge%%;*} -> train ${train%%;*} ($UUV_WORK/train-r$UUV_ROUND)"
