#!/usr/bin/env bash
# Installs the third-party peers the tests talk to into .peers/ (gitignored), never into the
# Rust build: the official Foxglove WebSocket client (@foxglove/ws-protocol, with the `ws`
# WebSocket implementation for Node) and Foxglove's schemas (@foxglove/schemas, against which
# the vendored deploy/foxglove/schemas/ are checked). Versions are pinned in
# scripts/peers/package.json. Needs Node >= 18 and npm; ~5 s with a warm npm cache.
# Tests that need a peer skip with a message naming this script when it has not been run.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=.peers/node
command -v node >/dev/null || { echo "install-peers: node not found (apt-get install nodejs npm)" >&2; exit 1; }
command -v npm >/dev/null || { echo "install-peers: npm not found (apt-get install npm)" >&2; exit 1; }
mkdir -p "$dest"
cp scripts/peers/package.json "$dest/package.json"
npm install --prefix "$dest" --no-audit --no-fund --no-package-lock --loglevel=error
node -e 'for (const p of ["@foxglove/ws-protocol", "@foxglove/schemas", "ws"]) {
  const v = require(require.resolve(p + "/package.json", { paths: [process.argv[1]] })).version;
  console.log(`install-peers: ${p} ${v}`);
}' "$PWD/$dest"
