#!/usr/bin/env bash
# One point of a sweep (`uuv-lab sweep`) per array task; the array size is the number of points
# (`uuv-lab sweep --config F --list` prints it). Gather afterwards (a dependent job):
#
#   n=$(uuv-lab sweep --config config/sweeps/dynamic-speeds.toml --list | tail -1 | cut -d' ' -f1)
#   job=$(UUV_SWEEP=config/sweeps/dynamic-speeds.toml sbatch --parsable --array=0-$((n-1)) deploy/slurm/sweep-array.sbatch)
#   UUV_SWEEP=config/sweeps/dynamic-speeds.toml UUV_SWEEP_GATHER=1 sbatch --dependency=afterok:$job deploy/slurm/sweep-array.sbatch
#
# Environment: UUV_LAB (default uuv-lab on PATH), UUV_SWEEP (the sweep file, required; its
# `out` must be on the shared file system), UUV_SWEEP_GATHER=1 (gather instead of a point).
#SBATCH --job-name=uuv-sweep
#SBATCH --cpus-per-task=1
#SBATCH --ntasks=1
#SBATCH --output=uuv-sweep-%j.out
set -euo pipefail
: "${UUV_SWEEP:?set UUV_SWEEP to the sweep file}"
UUV_LAB=${UUV_LAB:-uuv-lab}
cd "${UUV_REPO:-${SLURM_SUBMIT_DIR:-.}}"
if [ "${UUV_SWEEP_GATHER:-0}" = 1 ]; then
    exec "$UUV_LAB" sweep --config "$UUV_SWEEP" --gather
fi
exec "$UUV_LAB" sweep --config "$UUV_SWEEP" --task auto
