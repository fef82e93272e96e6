#!/usr/bin/env bash
# Join the shards of a sharded evaluation or dataset round (run after the array job:
# `sbatch --dependency=afterok:<array job id> deploy/slurm/merge.sbatch`).
#
# Environment:
#   UUV_LAB          the uuv-lab binary (default: uuv-lab on PATH)
#   UUV_MERGE_IN     glob of the shard folders, e.g. "$UUV_WORK/eval-shards/shard-*" (required)
#   UUV_MERGE_OUT    output folder: the evaluation, or the dataset the round is added to (required)
#   UUV_COMPARE_TO   optional: a single-process result the merge must equal (--compare-to)
#SBATCH --job-name=uuv-merge
#SBATCH --cpus-per-task=1
#SBATCH --ntasks=1
#SBATCH --output=uuv-merge-%j.out
set -euo pipefail
: "${UUV_MERGE_IN:?set UUV_MERGE_IN to the glob of the shard folders}"
: "${UUV_MERGE_OUT:?set UUV_MERGE_OUT to the output folder}"
UUV_LAB=${UUV_LAB:-uuv-lab}
cd "${UUV_REPO:-${SLURM_SUBMIT_DIR:-.}}"
# shellcheck disable=SC2086 # the glob expands to the shard folders
set -- $UUV_MERGE_IN
extra=()
[ -n "${UUV_COMPARE_TO:-}" ] && extra=(--compare-to "$UUV_COMPARE_TO")
exec "$UUV_LAB" merge --inputs "$@" --out "$UUV_MERGE_OUT" "${extra[@]}"
