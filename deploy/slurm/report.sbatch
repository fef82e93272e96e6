#!/usr/bin/env bash
# Print the merged evaluation's report into the job log and copy it next to the model.
#
# Environment: UUV_WORK (required): reads $UUV_WORK/eval/results.md.
#SBATCH --job-name=uuv-report
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --output=uuv-report-%j.out
set -euo pipefail
: "${UUV_WORK:?set UUV_WORK to a shared output directory}"
cat "$UUV_WORK/eval/results.md"
cp "$UUV_WORK/eval/results.md" "$UUV_WORK/REPORT.md"
echo "report: $UUV_WORK/REPORT.md (figures in $UUV_WORK/eval/)"
