#!/usr/bin/env bash
# A real single-node Slurm cluster on this machine, for CI: installs slurm-wlm and munge from
# the distribution when missing (Debian, as root), starts munged, slurmctld and slurmd with
# their state, spool, sockets and logs in a temporary folder, submits a sharded evaluation as
# an array job (deploy/slurm/eval-array.sbatch), waits for it, merges the shards with
# `uuv-lab merge` and checks the merged result equals the single-process run apart from
# wall-clock fields (`--compare-to`). Every daemon it started is stopped by pid on exit; it
# leaves nothing running and can be run again at once.
#
#   scripts/slurm-local.sh            # 3 shards of 3 obstacle counts x 4 maps, policy gap
#   SHARDS=4 EVAL_ARGS="--obstacles 30 --maps 20 --policy straight" scripts/slurm-local.sh
#   MODE=pipeline scripts/slurm-local.sh   # deploy/slurm/pipeline.sh at a tiny scale instead:
#                                          # dataset array -> merge -> train -> eval array ->
#                                          # merge -> report, as six dependent jobs
#
# UUV_LAB names the uuv-lab binary (default: builds the debug one, as CI's tests do);
# TIMEOUT_S bounds the wait for the job (default 300); KEEP=1 keeps the temporary folder.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
started=$(date +%s)
SHARDS=${SHARDS:-3}
EVAL_ARGS=${EVAL_ARGS:---obstacles 30,50,80 --maps 4 --policy gap}
TIMEOUT_S=${TIMEOUT_S:-300}
say() { echo "slurm-local: $*"; }

# 1. Packages (only when missing).
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
    if [ "$(id -u)" != 0 ]; then
        say "slurm-wlm and munge are missing and this is not root: install them first" >&2
        exit 1
    fi
    say "installing slurm-wlm and munge with apt-get"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
    # The packages' own services are not ours: stop them if the install started any.
    for svc in slurmctld slurmd munge; do
        if command -v systemctl >/dev/null && systemctl is-active --quiet "$svc" 2>/dev/null; then
            systemctl stop "$svc" || true
        fi
    done
fi
installed=$(date +%s)

# 2. The binary (CI passes the one its tests just built).
if [ -z "${UUV_LAB:-}" ]; then
    cargo build -q -p uuv-lab
    UUV_LAB="$repo/target/debug/uuv-lab"
fi
UUV_LAB=$(realpath "$UUV_LAB")

# 3. The cluster, in a temporary folder; every daemon's pid is recorded and killed on exit.
tmp=$(mktemp -d /tmp/uuv-slurm.XXXXXX)
chmod 755 "$tmp"
pids=()
cleanup() {
    local rc=$?
    for pid in "${pids[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        kill -9 "$pid" 2>/dev/null || true
    done
    if [ "$rc" != 0 ] && [ -d "$tmp/log" ]; then
        for f in "$tmp"/log/*; do echo "--- $f (last lines)"; tail -n 20 "$f"; done >&2
    fi
    if [ "${KEEP:-0}" = 1 ]; then say "kept $tmp"; else rm -rf "$tmp"; fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
mkdir -p "$tmp"/{state,spool,log,munge,work}
chmod 700 "$tmp/munge"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
host=$(hostname -s)
cpus=$(nproc)
ctld_port=$(free_port)
slurmd_port=$(free_port)
while [ "$slurmd_port" = "$ctld_port" ]; do slurmd_port=$(free_port); done

dd if=/dev/urandom of="$tmp/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$tmp/munge/munge.key"
munge_socket="$tmp/munge/munge.socket"
munged --foreground --force --key-file="$tmp/munge/munge.key" --socket="$munge_socket" \
    --pid-file="$tmp/munge/munged.pid" --log-file="$tmp/log/munged.log" \
    --seed-file="$tmp/munge/munged.seed" >>"$tmp/log/munged.out" 2>&1 &
pids+=($!)
for _ in $(seq 50); do [ -S "$munge_socket" ] && break; sleep 0.1; done
[ -S "$munge_socket" ] || { say "munged did not start" >&2; exit 1; }

conf="$tmp/slurm.conf"
cat >"$conf" <<CONF
ClusterName=uuvlocal
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$munge_socket
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/log/slurmctld.log
SlurmdLogFile=$tmp/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SlurmdParameters=config_overrides
ReturnToService=2
MailProg=/bin/true
MinJobAge=600
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$conf"
slurmctld -D -f "$conf" >>"$tmp/log/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -f "$conf" -N "$host" >>"$tmp/log/slurmd.out" 2>&1 &
pids+=($!)
for _ in $(seq 100); do
    if sinfo -h -N -o '%T' 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then break; fi
    sleep 0.3
done
sinfo -h -N -o '%T' | grep -qE '^(idle|mixed|allocated)' || { say "the node did not come up: $(sinfo -N 2>&1)" >&2; exit 1; }
say "cluster up on $host ($cpus CPUs) in $(($(date +%s) - installed)) s"

# Waits until none of the given jobs is queued or running, then checks every task completed.
wait_jobs() {
    local deadline=$(($(date +%s) + TIMEOUT_S)) ids
    ids=$(IFS=,; echo "$*")
    while [ -n "$(squeue -h -j "$ids" -o '%i' 2>/dev/null)" ]; do
        if [ "$(date +%s)" -gt "$deadline" ]; then
            say "jobs $ids still queued or running after ${TIMEOUT_S} s" >&2
            squeue -j "$ids" >&2 || true
            scancel $(echo "$ids" | tr , ' ') || true
            return 1
        fi
        sleep 2
    done
    local states
    states=$(for j in "$@"; do scontrol -o show job "$j" | grep -o 'JobState=[A-Z_]*'; done)
    say "jobs $ids finished: $(echo "$states" | sort | uniq -c | tr -s ' \n' ' ')"
    if echo "$states" | grep -qvx 'JobState=COMPLETED'; then
        say "a task did not complete; job logs:" >&2
        tail -n 20 "$tmp"/log/*.out "$work"/logs/* >&2 2>/dev/null || true
        return 1
    fi
}
work="$tmp/work"

if [ "${MODE:-eval}" = pipeline ]; then
    # 4'. The training pipeline of deploy/slurm/pipeline.sh at a tiny scale.
    ids=$(UUV_LAB="$UUV_LAB" UUV_WORK="$work" UUV_REPO="$repo" UUV_SHARDS="$SHARDS" \
        UUV_SAMPLES="${PIPE_SAMPLES:-3000}" UUV_DATASET_ARGS="--shard-samples 1000" \
        UUV_TRAIN_ARGS="--iterations 40 --batch 64" \
        UUV_EVAL_ARGS="--obstacles 30 --maps 3 --policy cnn" deploy/slurm/pipeline.sh)
    say "pipeline submitted: $ids"
    # shellcheck disable=SC2046 # the job ids of the pipeline's summary line
    wait_jobs $(echo "$ids" | grep -oE '[0-9]+' | sort -un)
    [ -s "$work/REPORT.md" ] || { say "no report in $work/REPORT.md" >&2; exit 1; }
    head -n 8 "$work/REPORT.md"
    say "pipeline done; total $(($(date +%s) - started)) s (install $((installed - started)) s)"
    exit 0
fi

# 4. The sharded evaluation as an array job, and the single-process run meanwhile.
job=$(UUV_LAB="$UUV_LAB" UUV_WORK="$work" UUV_EVAL_ARGS="$EVAL_ARGS" UUV_REPO="$repo" \
    sbatch --parsable --array="0-$((SHARDS - 1))" --output="$tmp/log/eval-%A_%a.out" \
    --chdir="$repo" deploy/slurm/eval-array.sbatch)
job=${job%%;*}
say "submitted array job $job ($SHARDS shards: $EVAL_ARGS)"
# shellcheck disable=SC2086 # EVAL_ARGS is a list of arguments
"$UUV_LAB" eval $EVAL_ARGS --out "$work/single" >/dev/null
wait_jobs "$job"

# 5. Merge and compare with the single run.
"$UUV_LAB" merge --inputs "$work"/eval-shards/shard-* --out "$work/merged" --compare-to "$work/single"
say "merged report equals the single-process run; total $(($(date +%s) - started)) s (install $((installed - started)) s)"
