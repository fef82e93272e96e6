#!/usr/bin/env bash
# Installs the third-party peers the tests talk to into the project's own folder .peers/node
# (gitignored), never into the Rust build: the official Foxglove WebSocket client
# (@foxglove/ws-protocol, with the `ws` WebSocket implementation for Node) and Foxglove's
# schemas (@foxglove/schemas, against which the vendored deploy/foxglove/schemas/ are checked).
# Versions are pinned in scripts/peers/package.json. Needs Node >= 18 and npm (as root on
# Debian without them: installed with apt-get). Idempotent: when the pinned versions are in
# .peers/node already it only checks them (well under a second); a fresh install takes ~5-10 s.
# Tests that need a peer skip with a message naming this script when it has not been run.
#
#   scripts/install-peers.sh     # then: cargo test -p uuv-e2e --test live
set -euo pipefail
cd "$(dirname "$0")/.."
dest=.peers/node
pins=scripts/peers/package.json

if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "install-peers: node/npm not found: installing Debian's nodejs and npm"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
    else
        echo "install-peers: node and npm are needed (apt-get install nodejs npm)" >&2
        exit 1
    fi
fi

# Prints the installed version of every pinned package; fails when one is missing or differs.
check() {
    node -e '
const path = require("path");
const [dest, pins] = process.argv.slice(1);
const want = require(pins).dependencies;
let ok = true;
for (const [p, v] of Object.entries(want)) {
  let got = "missing";
  try { got = require(path.join(dest, "node_modules", p, "package.json")).version; } catch (_) {}
  if (got !== v) ok = false;
  console.log(`install-peers: ${p} ${got}${got === v ? "" : ` (want ${v})`}`);
}
process.exit(ok ? 0 : 1);' "$PWD/$dest" "$PWD/$pins"
}

if [ -d "$dest/node_modules" ] && check >/dev/null 2>&1; then
    check
    echo "install-peers: already installed in $dest"
    exit 0
fi
mkdir -p "$dest"
cp "$pins" "$dest/package.json"
# No lifecycle scripts (none of these packages needs one), no lock file, no audit: only the
# pinned versions from the npm registry.
npm install --prefix "$dest" --ignore-scripts --no-audit --no-fund --no-package-lock \
    --loglevel=error
check
echo "install-peers: installed in $dest"
