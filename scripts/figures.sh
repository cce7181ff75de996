#!/usr/bin/env bash
# Regenerates the figures in docs/ (the README shows them): builds the server and the
# client, starts a server on a free loopback port, runs each scenario with a fixed seed
# and --plot (and a fixed run tag: the server seeds its filters from the field ids),
# copies the PNGs into docs/ and stops the server; then the browser test's screenshot
# of the live monitor becomes docs/monitor.png (the test prints the update rate it measured).
# Usage: bash scripts/figures.sh [SEED]   (default seed 1, the one the README names)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=lib/server.sh
source scripts/lib/server.sh
seed="${1:-1}"
scenarios=(experiment-a experiment-b experiment-c match kidnap border)

cargo build -q -p locus-server -p locus-client
bin=target/debug
work="$(mktemp -d)"
trap 'stop_server; rm -rf "$work"' EXIT
start_server "$bin" "$work/server.log"
echo "== server on $addr"

for s in "${scenarios[@]}"; do
  # The paper's experiments with its Table-1 noise; the rest with the default camera noise.
  noise=camera
  case "$s" in experiment-*) noise=table1 ;; esac
  echo "== locus sim $s --seed $seed --noise $noise"
  "$bin/locus" sim "$s" --seed "$seed" --noise "$noise" --plot "$work/plots" --run-tag "" --server "http://$addr" >"$work/$s.txt"
  cp "$work/plots/$s.png" "docs/$s.png"
done
echo "== wrote ${scenarios[*]/%/.png} into docs/"
LOCUS_SCREENSHOT="$PWD/docs/monitor.png" cargo test -q -p locus-tests --test monitor -- --nocapture
echo "== wrote docs/monitor.png"
