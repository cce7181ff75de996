#!/usr/bin/env bash
# How much one heavy client costs the others (issue 12: at most 2× another field's
# p99). Against one fresh release server: a light load (FIELDS fields × 5 robots at
# RATE frames/s, 2 beacon percepts a frame) alone, then the same light load while one
# robot of another field sends frames of 63 beacon percepts and the ball at HEAVY_RATE frames/s.
# Prints both p99s of the light load and their ratio, and what the heavy client got.
# Loopback only; every run lasts DURATION whole seconds (default 10) and stops by itself.
# Usage: bash scripts/isolation.sh [DURATION] [FIELDS] [RATE] [HEAVY_RATE]
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=lib/server.sh
source scripts/lib/server.sh
duration="${1:-10}"
fields="${2:-20}"
rate="${3:-10}"
heavy_rate="${4:-700}"

cargo build -q --release -p locus-server -p locus-client
bin="${CARGO_TARGET_DIR:-target}/release"
work="$(mktemp -d)"
server=""
heavy=""
cleanup() {
  if [[ -n "$heavy" ]]; then
    # SIGTERM: the heavy client deletes its field; wait so it does before the server goes.
    kill "$heavy" 2>/dev/null || true
    wait "$heavy" 2>/dev/null || true
  fi
  stop_server
  rm -rf "$work"
}
trap cleanup EXIT
# Both runs come from 127.0.0.1: their registrations are not a client to rate-limit.
cat >"$work/limits.toml" <<'TOML'
[limits]
requests_per_s_per_peer = 1000000.0
request_burst_per_peer = 1000000
TOML
start_server "$bin" "$work/server.log" --config "$work/limits.toml"

light() {
  "$bin/locus" load --server "http://$addr" --fields "$fields" --robots-per-field 5 \
    --rate "$rate" --duration "$duration" --ceiling-seconds 0 --json >"$1"
}
light "$work/alone.json"
# The heavy client starts a second before the light run and runs two seconds beyond
# its length, so it covers the light run's window (not always its setup).
"$bin/locus" load --server "http://$addr" --fields 1 --robots-per-field 1 \
  --rate "$heavy_rate" --percepts-per-frame 63 --duration $((duration + 2)) \
  --ceiling-seconds 0 --field-prefix heavy- --json >"$work/heavy.json" &
heavy=$!
sleep 1
light "$work/with.json"
heavy_status=0
wait "$heavy" || heavy_status=$?
heavy=""
if [[ "$heavy_status" -ne 0 ]]; then
  echo "the heavy client exited with $heavy_status"
fi
python3 - "$work/alone.json" "$work/with.json" "$work/heavy.json" <<'PY'
import json, sys
alone, with_heavy, heavy = (json.load(open(p)) for p in sys.argv[1:4])
ms = lambda r, k: r[k] / 1000
print(f"light load alone:          {alone['frames_per_s']:.0f} frames/s, p50 {ms(alone, 'latency_p50_us'):.1f} ms, p99 {ms(alone, 'latency_p99_us'):.1f} ms")
print(f"light load beside heavy:   {with_heavy['frames_per_s']:.0f} frames/s, p50 {ms(with_heavy, 'latency_p50_us'):.1f} ms, p99 {ms(with_heavy, 'latency_p99_us'):.1f} ms")
print(f"heavy client (64 percepts): {heavy['frames_per_s']:.0f} frames/s, p99 {ms(heavy, 'latency_p99_us'):.1f} ms, {heavy['pushbacks']} pushbacks")
print(f"p99 ratio (beside heavy / alone): {with_heavy['latency_p99_us'] / max(alone['latency_p99_us'], 1):.2f} (target ≤ 2)")
PY
