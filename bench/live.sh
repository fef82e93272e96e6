#!/usr/bin/env bash
# The live view's cost to the cycle (issue 22's target: cycle p99 with the live view and one
# connected client within 10 % of the p99 without it, same machine, same run): the main
# command's mission (config/runtime.toml: real time x20, scenarios/static-1.toml) without and
# with `--live` and the official Foxglove client (tests/live/foxglove_client.cjs, peers of
# scripts/install-peers.sh) subscribed to every channel, alternating. Prints one line per
# mission (cycle p50 / p99 / max in us, overruns, misses) and the medians of each case.
#
# Usage: bench/live.sh [REPEATS]   (default 4 missions per case)
# UUV_BIN=DIR takes the binaries from DIR (default target/release, built first unless
# UUV_BENCH_NO_BUILD=1).
set -euo pipefail
cd "$(dirname "$0")/.."
repeats=${1:-4}
bin=${UUV_BIN:-target/release}
if [ -z "${UUV_BIN:-}" ] && [ "${UUV_BENCH_NO_BUILD:-0}" != 1 ]; then
    cargo build --release --workspace --bins -q
fi
[ -d .peers/node/node_modules ] || scripts/install-peers.sh
out=bench/results/live-$(date -u +%Y%m%dT%H%M%SZ)
mkdir -p "$out"
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), $(nproc) cores; load $(cut -d' ' -f1-3 /proc/loadavg)"
topics="uuv/clock,uuv/vehicle_state,uuv/sonar_frame,uuv/guidance,uuv/actuation,uuv/world_status"
topics+=",uuv/health,uuv/obstacle_tracks,/sonar/scan,/vehicle/pose,/tf,/world/obstacles"
topics+=",/world/moving_obstacles,/tracker/tracks,/guidance/heading,/command,/latency,/supervisor/log"
row() {
    python3 - "$1" "$2" <<'EOF'
import json, sys
s = json.load(open(sys.argv[2] + "/summary.json"))
c = s["stages"]["cycle"]
print(f"{sys.argv[1]:4} {s['outcome']:8} cycles {s['cycles']:4} p50 {c['p50_ns']/1e3:8.1f} p99 {c['p99_ns']/1e3:8.1f} "
      f"max {c['max_ns']/1e3:8.1f} us  overruns {s['cycle_overruns']} misses {s['deadline_misses']}")
EOF
}
for i in $(seq "$repeats"); do
    "$bin/uuv-supervisor" run --no-build --no-figures --run-dir "$out/off$i" >"$out/off$i.out" 2>&1
    row off "$out/off$i" | tee -a "$out/rows.txt"
    "$bin/uuv-supervisor" run --no-build --no-figures --run-dir "$out/on$i" \
        --live 127.0.0.1:0 --live-wait 60 >"$out/on$i.out" 2>&1 &
    sup=$!
    for _ in $(seq 300); do grep -q "ws://" "$out/on$i.out" 2>/dev/null && break; sleep 0.1; done
    url=$(grep -o "ws://[0-9.:]*" "$out/on$i.out" | head -1)
    NODE_PATH=.peers/node/node_modules timeout 600 node tests/live/foxglove_client.cjs "$url" \
        "$topics" 600000 >"$out/client$i.jsonl" 2>"$out/client$i.err" || true
    wait "$sup"
    row on "$out/on$i" | tee -a "$out/rows.txt"
    echo "     client received $(grep -c '"topic"' "$out/client$i.jsonl") messages"
done
python3 - "$out/rows.txt" <<'EOF'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1])]
for case in ("off", "on"):
    r = [x for x in rows if x[0] == case]
    p50 = statistics.median(float(x[x.index("p50") + 1]) for x in r)
    p99 = statistics.median(float(x[x.index("p99") + 1]) for x in r)
    print(f"median {case:3}: cycle p50 {p50:.1f} us, p99 {p99:.1f} us ({len(r)} missions)")
EOF
