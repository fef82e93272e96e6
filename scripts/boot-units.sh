#!/usr/bin/env bash
# A real boot of deploy/systemd: a Debian bookworm container (systemd-nspawn, its own systemd
# as PID 1) gets the six binaries, the configuration, the units and the user `uuv`
# exactly as deploy/README.md installs them, starts uuv.target and checks, while the mission
# runs and after it:
#  - every process of the set runs as uuv, with no capabilities (CapEff = CapBnd = 0),
#    no_new_privs, a seccomp filter, and (PrivateUsers=) in a user namespace of its own;
#  - the five services run in a network namespace of their own (PrivateNetwork=), the
#    supervisor in the host's;
#  - /run/uuv is uuv's, mode 0750, and holds the iceoryx2 root; the run's shared memory in
#    /dev/shm is uuv's;
#  - the mission ends with the supervisor's exit 0 (unit result success), a summary.json and
#    a non-empty recording in /var/lib/uuv/runs/current;
#  - after it, /run/uuv is gone and no /dev/shm file of the run is left;
#  - a second mission with uuv-inference hanging at cycle 5 (UUV_FAULT in a drop-in) ends
#    the same way, the supervisor having killed the hung service and systemd restarted it.
# Needs root. Installs debootstrap and systemd-container (Debian packages) when missing and
# makes a minimal bookworm root once (ROOTFS, ~250 MB, a few minutes of downloads), copied
# afresh for every boot. UUV_BIN_DIR (default target/release) holds the binaries; KEEP=1
# keeps the container's folder; TIMEOUT_S (default 240) bounds the mission. Not in CI (the
# first run downloads a Debian root); docs/security.md has the measured run.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
BIN_DIR=${UUV_BIN_DIR:-target/release}
ROOTFS=${ROOTFS:-/var/tmp/uuv-boot-rootfs}
TIMEOUT_S=${TIMEOUT_S:-240}
bins=(supervisor sonar dynamics tracker inference control)
services=(sonar dynamics tracker inference control)

die() {
    echo "boot-units: $*" >&2
    exit 1
}
[ "$(id -u)" -eq 0 ] || die "needs root (systemd-nspawn)"
for b in "${bins[@]}"; do
    [ -x "$BIN_DIR/uuv-$b" ] || die "$BIN_DIR/uuv-$b missing: build the binaries first (deploy/README.md) or set UUV_BIN_DIR"
done
missing=()
command -v systemd-nspawn >/dev/null || missing+=(systemd-container)
command -v debootstrap >/dev/null || missing+=(debootstrap)
if [ "${#missing[@]}" -gt 0 ]; then
    echo "boot-units: installing ${missing[*]} (Debian packages)"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
if [ ! -x "$ROOTFS/usr/lib/systemd/systemd" ]; then
    echo "boot-units: making a bookworm root in $ROOTFS (debootstrap, once)"
    rm -rf "$ROOTFS.part"
    debootstrap --variant=minbase --include=systemd,systemd-sysv,dbus bookworm "$ROOTFS.part" \
        http://deb.debian.org/debian >"$ROOTFS.log" 2>&1 || die "debootstrap failed: $ROOTFS.log"
    mv "$ROOTFS.part" "$ROOTFS"
fi

work=$(mktemp -d /var/tmp/uuv-boot.XXXXXX)
root="$work/root"
ns_pid=
cleanup() {
    if [ -n "$ns_pid" ] && kill -0 "$ns_pid" 2>/dev/null; then
        kill -TERM "$ns_pid" 2>/dev/null || true # nspawn halts the container
        for _ in $(seq 1 30); do
            kill -0 "$ns_pid" 2>/dev/null || break
            sleep 1
        done
        kill -KILL "$ns_pid" 2>/dev/null || true
        wait "$ns_pid" 2>/dev/null || true
    fi
    if [ "${KEEP:-0}" = 1 ]; then
        echo "boot-units: kept $work"
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT
cp -a "$ROOTFS" "$root"

# deploy/README.md's install, into the container's root.
install -D -t "$root/opt/uuv/bin" "${bins[@]/#/$BIN_DIR/uuv-}"
install -D -m 644 config/runtime.toml "$root/etc/uuv/runtime.toml"
install -D -m 644 config/control.toml "$root/etc/uuv/control.toml"
install -D -m 644 config/vehicles/npsauv.toml "$root/etc/uuv/vehicle.toml"
install -D -m 644 scenarios/static-1.toml "$root/etc/uuv/scenario.toml"
install -D -m 644 models/default.safetensors "$root/etc/uuv/model.safetensors"
install -D -m 644 deploy/systemd/runtime.env "$root/etc/uuv/runtime.env"
install -D -m 644 deploy/systemd/uuv.sysusers "$root/etc/sysusers.d/uuv.conf"
install -D -m 644 -t "$root/etc/systemd/system" deploy/systemd/*.service deploy/systemd/uuv.target
# the container boots to a quiet multi-user system (no console login)
ln -sf /lib/systemd/system/multi-user.target "$root/etc/systemd/system/default.target"
rm -f "$root/etc/systemd/system/getty.target.wants/"* 2>/dev/null || true

echo "boot-units: booting $root"
systemd-nspawn --keep-unit --register=no --quiet -D "$root" -b --console=pipe \
    >"$work/console.log" 2>&1 &
ns_pid=$!
pid1=
for _ in $(seq 1 100); do
    pid1=$(pgrep -P "$ns_pid" -x systemd || true)
    [ -n "$pid1" ] && break
    sleep 0.2
done
[ -n "$pid1" ] || die "the container did not start: $(cat "$work/console.log")"
cx() { nsenter -t "$pid1" -a "$@"; }
state=
for _ in $(seq 1 120); do
    state=$(cx systemctl is-system-running 2>/dev/null || true)
    case "$state" in running | degraded) break ;; esac
    sleep 0.5
done
echo "boot-units: container PID 1 $(cx systemctl --version | head -1), state $state"
uuv_uid=$(cx id -u uuv) || die "no user uuv in the container (systemd-sysusers)"

failed=0
check() { # what, condition (already evaluated: 0 = pass)
    if [ "$2" -eq 0 ]; then echo "  ok   $1"; else echo "  FAIL $1"; failed=1; fi
}
# The running set: user, capabilities, namespaces of every unit, the bus's owners ($1: label).
sample() {
    echo "boot-units: $1: running set (uid of uuv: $uuv_uid)"
    printf '  %-11s %6s %5s %-18s %-18s %3s %3s %-8s %s\n' unit pid uid CapEff CapBnd nnp sec userns netns
    sup_net=$(cx readlink /proc/1/ns/net)
    for s in supervisor "${services[@]}"; do
        pid=$(cx systemctl show -p MainPID --value "uuv-$s.service")
        if [ -z "$pid" ] || [ "$pid" = 0 ]; then
            check "uuv-$s.service is running" 1
            continue
        fi
        st=$(cx cat "/proc/$pid/status")
        f() { awk -v k="$1:" '$1 == k { print $2 }' <<<"$st"; }
        uid=$(f Uid) eff=$(f CapEff) bnd=$(f CapBnd) nnp=$(f NoNewPrivs) sec=$(f Seccomp)
        userns=$(cx readlink "/proc/$pid/ns/user") netns=$(cx readlink "/proc/$pid/ns/net")
        [ "$netns" = "$sup_net" ] && net=host || net=private
        printf '  %-11s %6s %5s %-18s %-18s %3s %3s %-8s %s\n' "$s" "$pid" "$uid" "$eff" "$bnd" "$nnp" \
            "$sec" "${userns#user:}" "$net"
        check "uuv-$s: uid uuv, no capabilities, no_new_privs, seccomp" \
            "$([ "$uid" = "$uuv_uid" ] && [ "$eff" = 0000000000000000 ] && [ "$bnd" = 0000000000000000 ] &&
                [ "$nnp" = 1 ] && [ "$sec" = 2 ] && echo 0 || echo 1)"
        if [ "$s" = supervisor ]; then
            check "uuv-supervisor: host network (AF_INET kept for the live view)" "$([ $net = host ] && echo 0 || echo 1)"
        else
            check "uuv-$s: private network" "$([ $net = private ] && echo 0 || echo 1)"
        fi
    done
    # /run is the container's own tmpfs: looked at from inside
    run_stat=$(cx stat -c '%u %a' /run/uuv 2>/dev/null || echo missing)
    check "/run/uuv owned by uuv, mode 750 (uid and mode: $run_stat)" "$([ "$run_stat" = "$uuv_uid 750" ] && echo 0 || echo 1)"
    shm=$(cx find /dev/shm -maxdepth 1 -name 'uuvvehicle_*' -printf '%u\n' | sort | uniq -c | tr -s ' ')
    echo "  /dev/shm files of the run by owner: ${shm:-none}"
    check "the run's /dev/shm files are uuv's" "$([ -n "$shm" ] && ! grep -vq " uuv$" <<<"$shm" && echo 0 || echo 1)"

}
# One mission through uuv.target ($1: its label; $2 = sample: look at the running set): the running set sampled once every unit is
# active, then the mission's end.
mission() {
    rm -f "$root/var/lib/uuv/runs/current/summary.json"
    cx systemctl stop uuv.target # a target stays active after its units ended
    cx systemctl start uuv.target
    # sample the running set once every service is active and ready
    for _ in $(seq 1 120); do
        active=0
        for s in "${services[@]}" supervisor; do
            [ "$(cx systemctl is-active "uuv-$s.service" || true)" = active ] && active=$((active + 1))
        done
        [ "$active" -eq 6 ] && [ -n "$(cx ls /run/uuv/iox2 2>/dev/null)" ] && break
        sleep 0.5
    done
    sleep 2
    if [ "$2" = sample ]; then
        sample "$1"
    fi
    echo "boot-units: $1: waiting for the mission (at most $TIMEOUT_S s)"
    for _ in $(seq 1 $((TIMEOUT_S * 2))); do
        [ "$(cx systemctl is-active uuv-supervisor.service || true)" = active ] || break
        sleep 0.5
    done
    result=$(cx systemctl show -p Result --value uuv-supervisor.service)
    status=$(cx systemctl show -p ExecMainStatus --value uuv-supervisor.service)
    check "uuv-supervisor ended with exit 0, result $result (status $status)" \
        "$([ "$result" = success ] && [ "$status" = 0 ] && echo 0 || echo 1)"
    summary="$root/var/lib/uuv/runs/current/summary.json"
    if [ -f "$summary" ]; then
        python3 - "$summary" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
print("  summary: outcome %s, %d cycles, %d deadline misses, %d overruns, restarts %s, "
      "%d messages recorded (%d bytes), leftovers %s" % (
          json.dumps(s["outcome"]), s["cycles"], s["deadline_misses"], s["cycle_overruns"],
          s["restarts"], s["recorded"], s["recording_bytes"], s["leftovers"]))
for f in s["faults"][:4]:
    print("  fault seen:", json.dumps(f))
EOF
        check "summary.json and a recording in /var/lib/uuv/runs/current" \
            "$([ -s "$root/var/lib/uuv/runs/current/recording.mcap" ] && echo 0 || echo 1)"
    else
        check "summary.json in /var/lib/uuv/runs/current" 1
    fi
    sleep 2
    check "/run/uuv removed after the supervisor stopped" "$(cx test ! -e /run/uuv && echo 0 || echo 1)"
    left=$(cx find /dev/shm -maxdepth 1 -name 'uuvvehicle_*' | wc -l)
    check "no /dev/shm file of the run left ($left)" "$([ "$left" -eq 0 ] && echo 0 || echo 1)"
}

mission "mission 1" sample
# Mission 2: uuv-inference hangs at cycle 5 (UUV_FAULT in a drop-in, docs/faults.md); the
# supervisor, in a unit of its own, must see it silent, kill it (SIGKILL across the units'
# user namespaces: same UID), systemd restarts it (Restart=on-failure) into the same
# sandbox, and it rejoins a bus the four others kept (RemoveIPC= waits for the last unit).
mkdir -p "$root/etc/systemd/system/uuv-inference.service.d"
printf '[Service]\nEnvironment=UUV_FAULT=hang,at_cycle=5\n' \
    >"$root/etc/systemd/system/uuv-inference.service.d/fault.conf"
cx systemctl daemon-reload
# (not sampled: the hang, the kill and the restart come seconds after the start)
mission "mission 2 (inference hangs)" no-sample
restarts=$(cx systemctl show -p NRestarts --value uuv-inference.service)
check "uuv-inference restarted by systemd after the supervisor killed it (NRestarts $restarts)" \
    "$([ "${restarts:-0}" -ge 1 ] && echo 0 || echo 1)"
if [ "$failed" -ne 0 ]; then
    echo "boot-units: the journal of the set:"
    cx journalctl --no-pager -o short-monotonic -u 'uuv-*' | tail -60
    die "FAILED"
fi
echo "boot-units: OK"
