#!/usr/bin/env bash
# Real-time scheduling under load (issue 25, docs/security.md "Real-time scheduling"): the main
# command's mission through the real process set
#   - at 100x real time (a 10 ms cycle budget) beside two CPU hogs (one busy loop per core), and
#   - at 20x real time beside a compile (a from-scratch `cargo build --release -p uuv-lab` in a
#     scratch target directory),
# each without and with `--realtime` (SCHED_FIFO in pipeline order, mlockall), alternating, in one
# run on one machine. Prints one table row per mission: cycle overruns, deadline misses, rejected
# inputs, cycle p50 / p99 / max (ms) and what the processes got; writes the table to
# bench/results/realtime-<stamp>/table.md.
#
# Usage: bench/realtime.sh [REPEATS]   (default 2 missions per case; needs root, or LimitRTPRIO /
# RLIMIT_RTPRIO and RLIMIT_MEMLOCK raised, for the real-time cases to get SCHED_FIFO).
# UUV_BENCH_NO_BUILD=1 uses the release binaries as they are (no cargo build first).
set -euo pipefail
cd "$(dirname "$0")/.."
repeats=${1:-2}
out=bench/results/realtime-$(date -u +%Y%m%dT%H%M%SZ)
mkdir -p "$out"
[ "${UUV_BENCH_NO_BUILD:-0}" = 1 ] || cargo build --release --workspace --bins -q
sup=target/release/uuv-supervisor
cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
echo "CPU: $cpu, $(nproc) cores; kernel $(uname -r)" | tee "$out/machine.txt"

hogs=()
start_hogs() {
    for _ in $(seq "$(nproc)"); do
        bash -c 'while :; do :; done' &
        hogs+=($!)
    done
}
stop_load() {
    for p in "${hogs[@]}"; do kill "$p" 2>/dev/null || true; done
    wait "${hogs[@]}" 2>/dev/null || true
    hogs=()
}
start_compile() {
    local t="$out/compile-target"
    rm -rf "$t"
    (CARGO_TARGET_DIR="$t" cargo build --release -p uuv-lab -q >/dev/null 2>&1 || true) &
    hogs+=($!)
    sleep 5 # let rustc processes fill the cores
}
trap 'stop_load; pkill -P $$ 2>/dev/null || true' EXIT

mission() { # name scale load realtime
    local name=$1 scale=$2 load=$3 rt=$4 dir="$out/$1"
    local flags=(--time-scale "$scale" --no-build --no-figures --run-dir "$dir")
    [ "$rt" = on ] && flags+=(--realtime)
    case $load in hogs) start_hogs ;; compile) start_compile ;; esac
    "$sup" run "${flags[@]}" >"$dir.out" 2>&1 || true
    stop_load
    python3 - "$dir/summary.json" "$name" "$scale" "$load" "$rt" >>"$out/rows.txt" <<'EOF'
import json, sys
p, name, scale, load, rt = sys.argv[1:]
try:
    s = json.load(open(p))
except Exception as e:
    print(f"| {name} | {scale}x | {load} | {rt} | failed: {e} |||||||")
    sys.exit(0)
c = s["stages"]["cycle"]
ms = lambda k: f'{c[k] / 1e6:.2f}'
rej = sum(n for _, n in s["rejected_inputs"])
got = ", ".join(sorted({f'{e["role"]}: {e["policy"]} {e["priority"]}' for e in s.get("realtime", [])})) or "normal"
out = s["outcome"] if isinstance(s["outcome"], str) else "Aborted"
print(f'| {name} | {scale}x | {load} | {rt} | {out} | {s["cycles"]} | {s["cycle_overruns"]} | {s["deadline_misses"]} | {rej} | {ms("p50_ns")} | {ms("p99_ns")} | {ms("max_ns")} | {got} |')
EOF
    tail -1 "$out/rows.txt"
}

{
    echo "| run | scale | load | realtime | outcome | cycles | overruns | deadline misses | rejected inputs | cycle p50 ms | p99 ms | max ms | what the processes got |"
    echo "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|"
} >"$out/rows.txt"
for i in $(seq "$repeats"); do
    mission "hogs-off-$i" 100 hogs off
    mission "hogs-on-$i" 100 hogs on
    mission "compile-off-$i" 20 compile off
    mission "compile-on-$i" 20 compile on
done
cp "$out/rows.txt" "$out/table.md"
echo "table: $out/table.md"
