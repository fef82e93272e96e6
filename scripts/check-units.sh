#!/usr/bin/env bash
# Checks the systemd units of deploy/systemd (docs/security.md, "Least-privilege units"):
#  1. `systemd-analyze security --offline=true` on every service: fails when a unit's overall
#     exposure is above MAX_EXPOSURE (default 2.0, systemd's "OK");
#  2. `systemd-analyze verify` of every unit inside a temporary root (the host's own system
#     units, the project's units in /etc/systemd/system and stub executables at the ExecStart=
#     paths), failing on any message: verify only warns, and exits 0, on an unknown key or a
#     bad value, so its output is the verdict;
#  3. `systemd-sysusers --root` of deploy/systemd/uuv.sysusers: the user and group `uuv` the
#     units run as are created;
#  4. the units agree with each other and with runtime.env: every service runs as uuv, the
#     iceoryx2 root UUV_IPC_ROOT lies in the supervisor's RuntimeDirectory, and every unit may
#     write there, and uuv.target starts exactly these services.
# Installs systemd (Debian package) with apt-get when systemd-analyze is missing (CI runs as
# root on Debian). UNITS_DIR (default deploy/systemd) checks another copy of the units.
set -euo pipefail
cd "$(dirname "$0")/.."
UNITS_DIR=${UNITS_DIR:-deploy/systemd}
MAX_EXPOSURE=${MAX_EXPOSURE:-2.0}

need_systemd() {
    if command -v systemd-analyze >/dev/null && command -v systemd-sysusers >/dev/null; then
        return
    fi
    if [ "$(id -u)" -ne 0 ]; then
        echo "check-units: systemd-analyze is missing; install the Debian package systemd" \
            "(apt-get install systemd) or run as root" >&2
        exit 1
    fi
    echo "check-units: installing systemd (Debian package) for systemd-analyze"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends systemd >/dev/null
}
need_systemd
echo "check-units: $(systemd-analyze --version | head -1), units in $UNITS_DIR"

shopt -s nullglob
services=("$UNITS_DIR"/*.service)
units=("${services[@]}" "$UNITS_DIR"/*.target)
if [ "${#services[@]}" -eq 0 ]; then
    echo "check-units: no .service files in $UNITS_DIR" >&2
    exit 1
fi
failed=0
fail() {
    echo "check-units: FAIL: $*" >&2
    failed=1
}

# 1. Exposure (systemd's scale: 0 safest .. 10; --threshold takes tenths).
threshold=$(awk -v m="$MAX_EXPOSURE" 'BEGIN { printf "%d", m * 10 + 0.5 }')
printf '%-26s %s\n' unit exposure
for u in "${services[@]}"; do
    set +e
    out=$(systemd-analyze security --offline=true --threshold="$threshold" --no-pager "$u" 2>&1)
    rc=$?
    set -e
    line=$(grep 'Overall exposure level' <<<"$out" || true)
    level=$(sed -E 's/.*: ([0-9.]+) ([A-Z]+).*/\1 \2/' <<<"$line")
    printf '%-26s %s\n' "$(basename "$u")" "${level:-?}"
    if [ -z "$line" ]; then
        fail "$u: systemd-analyze security gave no exposure level:"$'\n'"$out"
    elif [ "$rc" -ne 0 ]; then
        fail "$u: exposure ${level% *} is above $MAX_EXPOSURE; what counts:"$'\n'"$(grep '✗' <<<"$out")"
    fi
done

# 2. verify, in a temporary root.
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
mkdir -p "$root/etc/systemd/system" "$root/usr/lib/systemd" "$root/etc/uuv" "$root/etc/sysusers.d"
cp -a /usr/lib/systemd/system "$root/usr/lib/systemd/"
cp "${units[@]}" "$root/etc/systemd/system/"
cp "$UNITS_DIR/runtime.env" "$root/etc/uuv/runtime.env"
# verify checks that each ExecStart= names an executable file; the stubs stand for the
# binaries (what they do is checked by the tests, not here).
for u in "${services[@]}"; do
    for exe in $(sed -nE 's/^ExecStart=[-@:+!]*([^ ]+).*/\1/p' "$u"); do
        mkdir -p "$root$(dirname "$exe")"
        printf '#!/bin/sh\nexit 0\n' >"$root$exe"
        chmod 755 "$root$exe"
    done
done
# One call for all: verify loads each unit's dependencies too, so a message appears once.
in_root=()
for u in "${units[@]}"; do
    in_root+=("/etc/systemd/system/$(basename "$u")")
done
set +e
out=$(systemd-analyze verify --root="$root" --no-pager "${in_root[@]}" 2>&1)
rc=$?
set -e
if [ "$rc" -ne 0 ] || [ -n "$out" ]; then
    fail "systemd-analyze verify (exit $rc) reports:"$'\n'"$out"
fi
echo "verify: ${#units[@]} units checked"

# 3. The service user.
cp "$UNITS_DIR/uuv.sysusers" "$root/etc/sysusers.d/uuv.conf"
systemd-sysusers --root="$root" >/dev/null 2>&1 || fail "systemd-sysusers rejected uuv.sysusers"
grep -q '^uuv:' "$root/etc/passwd" 2>/dev/null || fail "uuv.sysusers creates no user uuv"
grep -q '^uuv:' "$root/etc/group" 2>/dev/null || fail "uuv.sysusers creates no group uuv"

# 4. Consistency: one user, the bus inside the supervisor's runtime directory, writable by all.
key() { sed -nE "s/^$2=(.*)/\1/p" "$1" | tail -1; }
sup="$UNITS_DIR/uuv-supervisor.service"
rundir=$(key "$sup" RuntimeDirectory)
ipc_root=$(key "$UNITS_DIR/runtime.env" UUV_IPC_ROOT)
if [ -z "$rundir" ]; then
    fail "$sup has no RuntimeDirectory="
elif [[ "$ipc_root" != "/run/$rundir/"* ]]; then
    fail "UUV_IPC_ROOT=$ipc_root in runtime.env is not below the supervisor's RuntimeDirectory /run/$rundir"
fi
for u in "${services[@]}"; do
    [ "$(key "$u" User)" = uuv ] || fail "$u: User= is not uuv"
    [ "$(key "$u" Group)" = uuv ] || fail "$u: Group= is not uuv"
    grep -qE "^ReadWritePaths=(.* )?/run/$rundir( |$)" "$u" ||
        fail "$u: /run/$rundir (the iceoryx2 root) is not in ReadWritePaths="
done

# The target starts exactly the services there are.
wants=$(sed -nE 's/^Wants=(.*)/\1/p' "$UNITS_DIR/uuv.target" | tr ' ' '\n' | sort)
have=$(for u in "${services[@]}"; do basename "$u"; done | sort)
[ "$wants" = "$have" ] ||
    fail "uuv.target Wants= ($(echo $wants)) differs from the services in $UNITS_DIR ($(echo $have))"

if [ "$failed" -ne 0 ]; then
    echo "check-units: FAILED" >&2
    exit 1
fi
echo "check-units: OK (${#services[@]} services, exposure <= $MAX_EXPOSURE each)"
