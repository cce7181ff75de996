#!/usr/bin/env bash
# The README's scaling table: `locus load` against a fresh release `locus-server` for
# each row (so every row's RSS starts from an idle server), robots of 5 per field at
# 5 and 30 frames/s each. Prints one Markdown row per run: delivered frames/s, its
# share of the bare Health/Check ceiling measured in the same run, latency p50/p99,
# server CPU time per frame, resident memory (idle, under load, per robot) and the
# p99 of a health prober's Health/Check (every 20 ms on its own connection) meanwhile.
# The robots' clocks are independent (each starts at its own seeded random phase) but
# in the rows marked aligned (all send in the same instant: the worst burst); each row
# is measured after a 2 s warm-up, whose own latency p99 has a column of its own.
# Loopback only; each run lasts 2 + DURATION seconds (default 10) and stops by itself.
# Usage: bash scripts/scaling.sh [DURATION]  (SCALING_ROWS: see below)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=lib/server.sh
source scripts/lib/server.sh
duration="${1:-10}"
# fields robots-per-field rate clocks
rows=("2 5 5 independent" "2 5 30 independent" "20 5 5 independent" "20 5 30 independent"
  "100 5 5 independent" "100 5 30 independent" "100 5 30 aligned" "200 5 5 independent"
  "200 5 30 independent" "1000 5 5 independent")
# SCALING_ROWS="100 5 30 independent;1000 5 5 independent" measures only those rows.
if [[ -n "${SCALING_ROWS:-}" ]]; then
  IFS=';' read -ra rows <<<"$SCALING_ROWS"
fi

cargo build -q --release -p locus-server -p locus-client
bin="${CARGO_TARGET_DIR:-target}/release"
work="$(mktemp -d)"
server=""
trap 'stop_server; rm -rf "$work"' EXIT
# Room for 5,000 robots on 1,000 fields (besides `default`) and their streams; the
# registration burst of a large run is not a client to rate-limit here.
cat >"$work/scale.toml" <<'TOML'
[limits]
max_fields = 2000
max_robots = 8192
max_frame_streams = 8192
requests_per_s_per_peer = 1000000.0
request_burst_per_peer = 1000000
TOML

echo "| robots | Hz each | clocks | offered frames/s | delivered frames/s | × ceiling (Health/Check/s) | p50 ms | p99 ms | warm-up p99 ms | server CPU µs/frame | server RSS idle → loaded MiB | KiB/robot | Health/Check p99 ms under load | failed |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
for row in "${rows[@]}"; do
  read -r fields per rate clocks <<<"$row"
  start_server "$bin" "$work/server.log" --config "$work/scale.toml"
  robots=$((fields * per))
  # At most 256 streams per connection (the server's default limit).
  connections=$(((robots + 127) / 128))
  ((connections < 8)) && connections=8
  status=0
  "$bin/locus" load --server "http://$addr" --server-pid "$server" --fields "$fields" \
    --robots-per-field "$per" --rate "$rate" --duration "$duration" \
    --connections "$connections" --clocks "$clocks" --warmup 2 --json >"$work/report.json" \
    || status=$?
  stop_server
  python3 - "$work/report.json" "$rate" "$status" "$clocks" <<'PY'
import json, sys
path, rate, status, clocks = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
try:
    r = json.load(open(path))
except (OSError, ValueError):
    print(f"| run failed (exit {status}) |")
    sys.exit(0)
mib = lambda k: "?" if r.get(k) is None else f"{r[k] / 1024:.1f}"
cpu = r.get("server_cpu_us_per_frame")
per = r.get("server_rss_per_robot_kib")
print(
    f"| {r['robots']} | {rate:g} | {clocks} | {r['robots'] * rate:.0f} | {r['frames_per_s']:.0f} "
    f"| {r['share_of_ceiling']:.2f} ({r['ceiling_per_s']:.0f}) "
    f"| {r['latency_p50_us'] / 1000:.1f} | {r['latency_p99_us'] / 1000:.1f} "
    f"| {r['warmup_latency_p99_us'] / 1000:.1f} "
    f"| {'?' if cpu is None else f'{cpu:.0f}'} "
    f"| {mib('server_rss_before_kib')} → {mib('server_rss_after_kib')} "
    f"| {'?' if per is None else f'{per:.0f}'} "
    f"| {r['health_p99_us'] / 1000:.1f} | {r['robots_failed']} |"
)
PY
done
