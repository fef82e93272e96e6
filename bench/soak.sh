#!/usr/bin/env bash
# Soak of the process set (issue 25 item 5, docs/security.md "Soak"): `uuv-supervisor soak`
# with the release binaries for at least CYCLES decision cycles (default 10,000): the three
# designed scenarios in turn, one injected restart per mission (sonar, dynamics, tracker,
# inference, control in turn), every process's memory, descriptors and threads and this
# user's /dev/shm files sampled every 100 ms, every recording counted against its cycles.
# Writes bench/results/soak-<stamp>/ (samples.csv, missions.csv, soak.json, soak.md,
# soak.png) and exits 4 when a check fails.
#
# Usage: bench/soak.sh [CYCLES] [TIME_SCALE]   (default 10000 cycles at 20x real time:
# ~10 minutes). UUV_BENCH_NO_BUILD=1 uses the release binaries as they are.
set -euo pipefail
cd "$(dirname "$0")/.."
cycles=${1:-10000}
scale=${2:-20}
out=bench/results/soak-$(date -u +%Y%m%dT%H%M%SZ)
[ "${UUV_BENCH_NO_BUILD:-0}" = 1 ] || cargo build --release --workspace --bins -q
mkdir -p bench/results
cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
echo "CPU: $cpu, $(nproc) cores; kernel $(uname -r)"
# glibc's per-thread caches (tcache: up to 7 freed blocks per size class and thread) count
# as heap in use and stay resident, and fill over a soak's varied allocation sizes: a bounded
# cache that reads as a slow leak. Off, the heap in use is what the program holds
# (docs/security.md, "Soak"); UUV_SOAK_GLIBC_DEFAULTS=1 soaks with the defaults.
if [ "${UUV_SOAK_GLIBC_DEFAULTS:-0}" != 1 ]; then
    export GLIBC_TUNABLES=${GLIBC_TUNABLES:+$GLIBC_TUNABLES:}glibc.malloc.tcache_count=0
fi
echo "allocator: ${GLIBC_TUNABLES:-glibc defaults}"
target/release/uuv-supervisor soak --cycles "$cycles" --time-scale "$scale" --no-build --out "$out"
