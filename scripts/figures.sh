#!/usr/bin/env bash
# Regenerates the figures in docs/ (the README shows them): builds the server and the
# client, starts a server on a free loopback port, runs each scenario with a fixed seed
# and --plot (and a fixed run tag: the server seeds its filters from the field ids),
# copies the PNGs into docs/ and stops the server; then the browser test's screenshot
# of the live monitor becomes docs/monitor.png (the test prints the update rate it measured).
# Usage: bash scripts/figures.sh [SEED]   (default seed 1, the one the README names)
set -euo pipefail
cd "$(dirname "$0")/.."
seed="${1:-1}"
scenarios=(experiment-a experiment-b experiment-c match kidnap border)

cargo build -q -p locus-server -p locus-client
bin=target/debug
work="$(mktemp -d)"
log="$work/server.log"
"$bin/locus-server" --listen 127.0.0.1:0 --http none --data-dir none --color never >"$log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -rf "$work"' EXIT

# The server logs the port it bound.
addr=""
for _ in $(seq 1 100); do
  addr="$(sed -n 's/.*locus-server listening addr=\([0-9.:]*\).*/\1/p' "$log" | head -n 1)"
  [[ -n "$addr" ]] && break
  sleep 0.1
done
[[ -n "$addr" ]] || { echo "server did not start:"; cat "$log"; exit 1; }
echo "== server on $addr"

for s in "${scenarios[@]}"; do
  echo "== locus sim $s --seed $seed"
  "$bin/locus" sim "$s" --seed "$seed" --plot "$work/plots" --run-tag "" --server "http://$addr" >"$work/$s.txt"
  cp "$work/plots/$s.png" "docs/$s.png"
done
echo "== wrote ${scenarios[*]/%/.png} into docs/"
LOCUS_SCREENSHOT="$PWD/docs/monitor.png" cargo test -q -p locus-tests --test monitor -- --nocapture
echo "== wrote docs/monitor.png"
