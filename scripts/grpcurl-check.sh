#!/usr/bin/env bash
# Starts the release server on a free loopback port and checks it with grpcurl:
# reflection (list, describe), GetField on `default`, and health.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release -p locus-server
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
addr="127.0.0.1:${port}"
log=$(mktemp)
data=$(mktemp -d)
./target/release/locus-server --listen "$addr" --data-dir "$data" --http none >"$log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -rf "$data"' EXIT

for _ in $(seq 1 100); do
  grpcurl -plaintext "$addr" grpc.health.v1.Health/Check >/dev/null 2>&1 && break
  sleep 0.1
done

fail() { echo "grpcurl-check: $*" >&2; cat "$log" >&2; exit 1; }

services=$(grpcurl -plaintext "$addr" list)
echo "$services"
grep -qx 'locus.v1.Localization' <<<"$services" || fail "list does not show locus.v1.Localization"

grpcurl -plaintext "$addr" describe locus.v1.Localization >/tmp/locus-describe.txt \
  || fail "describe failed"
grep -q 'rpc StreamFrames' /tmp/locus-describe.txt || fail "describe lacks StreamFrames"
grpcurl -plaintext "$addr" describe locus.v1.Frame | grep -q 'capture_time_us' \
  || fail "describe locus.v1.Frame lacks capture_time_us"

grpcurl -plaintext -d '{"field_id": "default"}' "$addr" locus.v1.Localization/GetField \
  >/tmp/locus-field.json || fail "GetField default failed"
python3 - /tmp/locus-field.json <<'PY' || fail "GetField default is not the four-legged-2005 preset"
import json, sys
f = json.load(open(sys.argv[1]))
m = f["map"]
assert f["fieldId"] == "default", f
assert m["preset"] == "four-legged-2005", m["preset"]
assert len(m["landmarks"]) == 4, m["landmarks"]
assert len(m["goals"]) == 2, m["goals"]
print("GetField default: %d beacons, %d goals" % (len(m["landmarks"]), len(m["goals"])))
PY

health=$(grpcurl -plaintext "$addr" grpc.health.v1.Health/Check)
echo "$health"
grep -q '"SERVING"' <<<"$health" || fail "health is not SERVING"
health=$(grpcurl -plaintext -d '{"service": "locus.v1.Localization"}' "$addr" grpc.health.v1.Health/Check)
grep -q '"SERVING"' <<<"$health" || fail "locus.v1.Localization health is not SERVING"

# Graceful shutdown on SIGTERM, bounded.
kill -TERM "$pid"
for _ in $(seq 1 100); do
  kill -0 "$pid" 2>/dev/null || break
  sleep 0.1
done
kill -0 "$pid" 2>/dev/null && fail "server still running 10 s after SIGTERM"
grep -q 'final snapshot written' "$log" || fail "no final snapshot at shutdown"
test -s "$data/locus.redb" || fail "no store file in --data-dir"
trap - EXIT
rm -rf "$data"
echo "grpcurl-check: ok"
