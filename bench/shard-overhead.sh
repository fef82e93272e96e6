#!/usr/bin/env bash
# The sharding overhead (setup + merge) against the work, for a sharded evaluation: one
# process with T threads against T shards of one thread each, run at the same time, then
# `uuv-lab merge --compare-to` the single run.
#
#   bench/shard-overhead.sh                     # the issue's case: expert, Table 1 (900 missions), 4 shards
#   SHARDS=2 EVAL_ARGS="--policy gap --obstacles 30 --maps 50" bench/shard-overhead.sh
#
# Prints: the single run's wall time; per shard, the process's wall time and the missions'
# wall time (results.json `wall_s`), the difference being its setup (start, exe hash, maps,
# writing); the merge's wall time; and overhead = (slowest shard's setup + merge) / single
# run's mission wall time. Uses target/release/uuv-lab (cargo build --release -p uuv-lab).
set -euo pipefail
cd "$(dirname "$0")/.."
SHARDS=${SHARDS:-4}
EVAL_ARGS=${EVAL_ARGS:---policy expert --obstacles 30,50,80 --maps 300}
lab=${UUV_LAB:-target/release/uuv-lab}
out=${OUT:-target/shard-overhead}
rm -rf "$out" && mkdir -p "$out"
now() { date +%s.%N; }
wall() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["wall_s"])' "$1/results.json"; }
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
t0=$(now)
# shellcheck disable=SC2086 # EVAL_ARGS is a list of arguments
"$lab" eval $EVAL_ARGS --threads "$SHARDS" --out "$out/single" >/dev/null
t1=$(now)
pids=()
for i in $(seq 0 $((SHARDS - 1))); do
    ( s=$(now)
      # shellcheck disable=SC2086
      "$lab" eval $EVAL_ARGS --threads 1 --shard "$i/$SHARDS" --out "$out/shard-$i" >/dev/null
      echo "$s $(now)" >"$out/time-$i" ) &
    pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
t2=$(now)
"$lab" merge --inputs "$out"/shard-* --out "$out/merged" --compare-to "$out/single" | tail -1
t3=$(now)
python3 - "$out" "$SHARDS" "$t0" "$t1" "$t2" "$t3" "$(wall "$out/single")" <<'PY'
import json, sys
out, n = sys.argv[1], int(sys.argv[2])
t0, t1, t2, t3, single_work = map(float, sys.argv[3:8])
print(f"single process, {n} threads: {t1 - t0:.1f} s wall ({single_work:.1f} s missions)")
setups = []
for i in range(n):
    s, e = map(float, open(f"{out}/time-{i}").read().split())
    w = json.load(open(f"{out}/shard-{i}/results.json"))["wall_s"]
    setups.append((e - s) - w)
    print(f"shard {i}/{n}, 1 thread: {e - s:.1f} s wall, {w:.1f} s missions, setup {(e - s) - w:.2f} s")
merge = t3 - t2
print(f"all shards: {t2 - t1:.1f} s wall; merge (with --compare-to): {merge:.2f} s")
ovh = max(setups) + merge
print(f"overhead (slowest shard setup + merge) = {ovh:.2f} s = {100 * ovh / single_work:.2f} % of the single run's {single_work:.1f} s of missions")
print(f"sharded total / single total: {(t3 - t1) / (t1 - t0):.3f}")
PY
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
