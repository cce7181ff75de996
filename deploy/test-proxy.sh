#!/usr/bin/env bash
# End-to-end test of sharding behind a real proxy, on loopback only: three release
# locus-server instances behind nginx configured by deploy/nginx/locus.conf (its ports
# and instances those of this run). Checks that
#   1. 30 fields created through the proxy each live on exactly one instance, and on
#      more than one instance in all;
#   2. the x-locus-field routing key is checked by the server (a mismatch is
#      INVALID_ARGUMENT);
#   3. a `locus sim` scenario through the proxy gives the same estimates as the same
#      scenario, seed and server parameters on a direct connection;
#   4. `locus load` through the proxy delivers every frame without errors;
#   5. the web monitor through the proxy (the second server block of locus.conf): its
#      field listing holds all 30 fields, once each; for a field of each instance the
#      SSE world feed through the proxy delivers snapshots of that field, and a
#      WatchWorld through the proxy streams it;
#   6. stopping one instance affects only its fields: a WatchWorld through the proxy on
#      another instance's field keeps streaming, the other fields answer, the stopped
#      instance's fields answer UNAVAILABLE, and the monitor's listing has the other
#      instances' fields and the stopped one as not answering;
#   7. restarted on its --data-dir, that instance serves its fields again;
#   8. with tokens on two more instances behind a second nginx, the monitor's listing
#      and a field's world through the proxy answer 401 without a token and every
#      instance answers with one (in the query, as the page sends it, or a header).
# Needs nginx (scripts/test.sh installs it). Stops everything it started.
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=deploy/nginx/loopback.sh
source deploy/nginx/loopback.sh
loopback_setup test-proxy
trap 'stop_started; [[ -f $work/nginx-auth/nginx.pid ]] && kill "$(cat "$work/nginx-auth/nginx.pid")" 2>/dev/null; rm -rf "$work"' EXIT
fail() {
  echo "test-proxy: FAILED: $*" >&2
  for f in "$work"/*.log; do echo "--- $f" >&2; tail -20 "$f" >&2; done
  exit 1
}
wait_health() { # URL
  for _ in $(seq 1 100); do
    "$locus" health --server "$1" --connect-timeout 0.2 >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  return 1
}

ports=()
http_ports=()
for i in 0 1 2; do
  ports+=("$(free_port)")
  http_ports+=("$(free_port)")
done
proxy_port=$(free_port)
proxy="http://127.0.0.1:$proxy_port"
monitor="http://127.0.0.1:$(free_port)"
direct=()
start_instance() { # index
  local i=$1
  "$server" --listen "127.0.0.1:${ports[$i]}" --config deploy/cluster.toml \
    --data-dir "$work/data$i" --http "127.0.0.1:${http_ports[$i]}" >>"$work/server$i.log" 2>&1 &
  pids[i]=$!
}
for i in 0 1 2; do
  start_instance "$i"
  direct+=("http://127.0.0.1:${ports[$i]}")
done
for u in "${direct[@]}"; do wait_health "$u" || fail "instance $u did not start"; done

# The shipped deploy/nginx/locus.conf as it is, with this run's instances and port.
nginx_prefix "$work/nginx" "127.0.0.1:$proxy_port" "${monitor#http://}" \
  "${ports[*]/#/127.0.0.1:}" "${http_ports[*]/#/127.0.0.1:}"
nginx -t -p "$work/nginx" -c "$work/nginx/locus.conf" >"$work/nginx-t.log" 2>&1 || fail "nginx -t: $(cat "$work/nginx-t.log")"
nginx -p "$work/nginx" -c "$work/nginx/locus.conf" >"$work/nginx.log" 2>&1 || fail "nginx did not start"
wait_health "$proxy" || fail "no answer through the proxy"
cluster=$(IFS=,; echo "${direct[*]}")

echo "== 1. 30 fields through the proxy, each on exactly one instance"
for i in $(seq -w 1 30); do
  "$locus" create-field "shard-$i" --server "$proxy" >/dev/null || fail "create-field shard-$i through the proxy"
done
"$locus" fields --cluster "$cluster" --json >"$work/cluster.json" || fail "locus fields --cluster"
"$locus" fields --cluster "$cluster"
python3 - "$work/cluster.json" <<'PY' || fail "fields are not sharded one per instance"
import collections, json, sys
rows = [r for r in json.load(open(sys.argv[1])) if r["field_id"].startswith("shard-")]
where = collections.defaultdict(list)
for r in rows:
    where[r["field_id"]].append(r["server"])
assert len(where) == 30, f"{len(where)} of 30 fields found"
two = {f: s for f, s in where.items() if len(s) != 1}
assert not two, f"fields on more than one instance: {two}"
per = collections.Counter(s[0] for s in where.values())
print("fields per instance:", dict(per))
assert len(per) >= 2, "all fields landed on one instance: the routing key is not hashed"
PY
# Each field answers through the proxy (so the proxy routes its reads to its instance).
for i in $(seq -w 1 30); do
  "$locus" field "shard-$i" --server "$proxy" --json >/dev/null || fail "GetField shard-$i through the proxy"
done

echo "== 2. a routing key that disagrees with the request is INVALID_ARGUMENT"
if command -v grpcurl >/dev/null; then
  out=$(grpcurl -plaintext -H 'x-locus-field: shard-01' -d '{"field_id": "shard-02"}' \
    "127.0.0.1:${ports[0]}" locus.v1.Localization/GetField 2>&1 || true)
  grep -q "InvalidArgument" <<<"$out" || fail "mismatched routing key: $out"
  grep -q "x-locus-field" <<<"$out" || fail "mismatched routing key error does not name x-locus-field: $out"
  echo "ok: $out" | head -3
else
  echo "(grpcurl not installed: checked by the server's unit tests only)"
fi

echo "== 3. the same scenario through the proxy and directly gives the same estimates"
"$locus" sim experiment-a --seed 3 --run-tag proxy-check --server "$proxy" --json >"$work/sim-proxy.json" || fail "sim through the proxy"
"$locus" sim experiment-a --seed 3 --run-tag proxy-check --server "${direct[1]}" --json >"$work/sim-direct.json" || fail "sim direct"
python3 - "$work/sim-proxy.json" "$work/sim-direct.json" <<'PY' || fail "proxied and direct estimates differ"
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:])
def estimates(r):
    # Everything the server answered; wall-clock timings differ between runs.
    drop = {"elapsed_s", "wall_s", "frames_per_s", "latency", "latency_ms"}
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in drop}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v
    return strip(r)
ea, eb = estimates(a), estimates(b)
assert ea == eb, "reports differ:\n" + json.dumps(ea)[:600] + "\n" + json.dumps(eb)[:600]
print("identical reports:", len(json.dumps(ea)), "bytes of estimates and errors")
PY

echo "== 4. locus load through the proxy"
"$locus" load --server "$proxy" --fields 12 --robots-per-field 3 --rate 20 --duration 4 --json \
  >"$work/load.json" || fail "locus load through the proxy"
python3 - "$work/load.json" <<'PY' || fail "load through the proxy lost frames"
import json, sys
r = json.load(open(sys.argv[1]))
print({k: r[k] for k in r if not isinstance(r[k], (dict, list))})
assert r["errors"] == 0, r
assert r["frames"] > 0.9 * 12 * 3 * 20 * 4, r
PY

echo "== 5. the web monitor and WatchWorld through the proxy"
curl -fsS "$monitor/" | grep -q "<title>Locus monitor</title>" || fail "the monitor page through the proxy"
curl -fsS "$monitor/monitor.js" -o /dev/null || fail "monitor.js through the proxy"
curl -fsS "$monitor/api/fields" -o "$work/monitor-fields.json" || fail "the monitor's field listing through the proxy"
python3 - "$work/monitor-fields.json" "$work/cluster.json" "$work/one-per-instance.txt" <<'PY' || fail "the monitor's listing through the proxy"
import collections, json, sys
instances = json.load(open(sys.argv[1]))["instances"]
assert len(instances) == 3 and all(instances), f"not every instance answered: {instances}"
ids = collections.Counter(f["field_id"] for inst in instances for f in inst.get("fields", []))
shards = {f for f in ids if f.startswith("shard-")}
assert len(shards) == 30, f"{len(shards)} of 30 fields in the monitor's listing"
twice = {f: n for f, n in ids.items() if n != 1}
assert not twice, f"fields listed more than once: {twice}"
rows = [r for r in json.load(open(sys.argv[2])) if r["field_id"].startswith("shard-")]
assert shards == {r["field_id"] for r in rows}, "the listing and `locus fields --cluster` differ"
# One field of each instance, for the feeds below.
first = {}
for r in sorted(rows, key=lambda r: r["field_id"]):
    first.setdefault(r["server"], r["field_id"])
assert len(first) == 3, f"fields on {len(first)} of 3 instances"
open(sys.argv[3], "w").write("".join(f + "\n" for f in first.values()))
print("ok: the listing through the proxy holds all 30 fields, once each;",
      [len(i.get("fields", [])) for i in instances], "fields per instance")
PY
while read -r f; do
  python3 - "$monitor/api/fields/$f/feed" "$f" <<'PY' || fail "the SSE feed of $f through the proxy"
import json, sys, urllib.request
url, field = sys.argv[1:]
worlds, event = 0, None
with urllib.request.urlopen(url, timeout=10) as feed:
    for raw in feed:
        line = raw.decode().rstrip("\n")
        if line.startswith("event:"):
            event = line.split(":", 1)[1].strip()
        elif line.startswith("data:") and event == "world":
            world = json.loads(line.split(":", 1)[1])
            assert world["field_id"] == field, f"a world of {world['field_id']} on the feed of {field}"
            worlds += 1
            if worlds == 3:
                break
        elif line.startswith("data:"):
            raise SystemExit(f"event {event}: {line}")
assert worlds == 3, f"{worlds} worlds"
print(f"ok: the SSE feed of {field} through the proxy delivered {worlds} snapshots of it")
PY
  "$locus" world "$f" --server "$proxy" --watch --rate 10 --count 3 --json >"$work/watch-$f.json" ||
    fail "WatchWorld of $f through the proxy"
  [[ $(wc -l <"$work/watch-$f.json") -eq 3 ]] || fail "WatchWorld of $f through the proxy: $(wc -l <"$work/watch-$f.json") of 3 states"
  grep -q "\"$f\"" "$work/watch-$f.json" || fail "WatchWorld of $f through the proxy streamed another field"
done <"$work/one-per-instance.txt"
echo "ok: WatchWorld through the proxy streams a field of each instance"
code=$(curl -s -o /dev/null -w '%{http_code}' "$monitor/api/fields/no-such-field/world")
[[ $code == 404 ]] || fail "an unknown field through the monitor proxy: HTTP $code, not 404"

echo "== 6. stopping one instance affects only its fields"
victim=${direct[2]}
python3 - "$work/cluster.json" "$victim" "$work/victim.txt" "$work/survivors.txt" <<'PY'
import json, sys
rows = [r for r in json.load(open(sys.argv[1])) if r["field_id"].startswith("shard-")]
victim = [r["field_id"] for r in rows if r["server"] == sys.argv[2]]
others = [r["field_id"] for r in rows if r["server"] != sys.argv[2]]
open(sys.argv[3], "w").write("".join(f + "\n" for f in victim))
open(sys.argv[4], "w").write("".join(f + "\n" for f in others))
PY
survivor=$(head -1 "$work/survivors.txt")
# A watcher through the proxy on a surviving field, spanning the stop.
"$locus" world "$survivor" --server "$proxy" --watch --rate 10 --count 30 --json >"$work/watch.json" 2>"$work/watch.log" &
watcher=$!
sleep 1
kill "${pids[2]}"; wait "${pids[2]}" 2>/dev/null || true
wait "$watcher" || fail "the watcher on $survivor (another instance) stopped when instance 3 did"
states=$(wc -l <"$work/watch.json")
[[ $states -ge 30 ]] || fail "the watcher on $survivor got $states of 30 states"
echo "ok: the watcher on $survivor got all 30 states across the stop"
while read -r f; do
  [[ -z $f ]] && continue
  "$locus" world "$f" --server "$proxy" --json >/dev/null || fail "surviving field $f does not answer"
done <"$work/survivors.txt"
down=0
while read -r f; do
  [[ -z $f ]] && continue
  set +e
  "$locus" world "$f" --server "$proxy" --json >/dev/null 2>"$work/down.err"
  code=$?
  set -e
  [[ $code -eq 4 ]] || fail "field $f of the stopped instance: exit $code ($(cat "$work/down.err")), not 4 (UNAVAILABLE)"
  down=$((down + 1))
done <"$work/victim.txt"
echo "ok: $(wc -l <"$work/survivors.txt") fields still answer, $down fields of the stopped instance answer UNAVAILABLE"
curl -fsS "$monitor/api/fields" -o "$work/monitor-down.json" || fail "the monitor's listing with an instance down"
python3 - "$work/monitor-down.json" "$work/survivors.txt" <<'PY' || fail "the monitor's listing with an instance down"
import json, sys
instances = json.load(open(sys.argv[1]))["instances"]
assert instances[2] is None and all(instances[:2]), f"instance 3 should be the one not answering: {instances}"
listed = {f["field_id"] for i in instances[:2] for f in i.get("fields", []) if f["field_id"].startswith("shard-")}
survivors = {l.strip() for l in open(sys.argv[2]) if l.strip()}
assert listed == survivors, f"listed {sorted(listed)} != surviving {sorted(survivors)}"
print(f"ok: the monitor lists the {len(listed)} surviving fields and 1 instance not answering")
PY

echo "== 7. the stopped instance restarts on its data directory and its fields come back"
start_instance 2
wait_health "$victim" || fail "instance 3 did not restart"
while read -r f; do
  [[ -z $f ]] && continue
  "$locus" field "$f" --server "$proxy" --json >/dev/null || fail "field $f did not come back after the restart"
done <"$work/victim.txt"
echo "ok: the $down fields of instance 3 answer through the proxy again"

echo "== 8. the monitor through the proxy with tokens: the page's token reaches every instance"
secret=monitor-check-secret
printf '[[auth.tokens]]\nname = "watcher"\nrole = "observer"\nsha256 = "%s"\n' \
  "$(printf %s "$secret" | "$server" hash-token)" >"$work/tokens.toml"
auth_grpc=() auth_http=()
for i in 0 1; do
  auth_grpc+=("127.0.0.1:$(free_port)")
  auth_http+=("127.0.0.1:$(free_port)")
  "$server" --listen "${auth_grpc[$i]}" --http "${auth_http[$i]}" --config "$work/tokens.toml" \
    --data-dir none >>"$work/auth$i.log" 2>&1 &
  pids+=($!)
done
auth_monitor="127.0.0.1:$(free_port)"
nginx_prefix "$work/nginx-auth" "127.0.0.1:$(free_port)" "$auth_monitor" "${auth_grpc[*]}" "${auth_http[*]}"
nginx -p "$work/nginx-auth" -c "$work/nginx-auth/locus.conf" >"$work/nginx-auth.log" 2>&1 || fail "the second nginx did not start"
for a in "${auth_grpc[@]}"; do wait_health "http://$a" || fail "token instance $a did not start"; done
for _ in $(seq 1 50); do curl -fs -o /dev/null "http://${auth_http[1]}/healthz" && break; sleep 0.1; done
code=$(curl -s -o /dev/null -w '%{http_code}' "http://$auth_monitor/api/fields")
[[ $code == 401 ]] || fail "the listing through the proxy without a token: HTTP $code, not 401"
code=$(curl -s -o /dev/null -w '%{http_code}' "http://$auth_monitor/api/fields/default/world")
[[ $code == 401 ]] || fail "a field's world through the proxy without a token: HTTP $code, not 401"
for how in "?token=$secret" ""; do
  curl -fsS -H "authorization: Bearer $secret" "http://$auth_monitor/api/fields$how" -o "$work/auth-fields.json" ||
    fail "the listing through the proxy with the token ($how)"
  python3 -c 'import json, sys; i = json.load(open(sys.argv[1]))["instances"]; assert len(i) == 2 and all(i), i' \
    "$work/auth-fields.json" || fail "not every token instance answered the listing: $(head -c 300 "$work/auth-fields.json")"
done
curl -fsS -o /dev/null "http://$auth_monitor/api/fields/default/world?token=$secret" ||
  fail "a field's world through the proxy with the token in the query"
kill "$(cat "$work/nginx-auth/nginx.pid")"
echo "ok: without a token the listing and a field's world answer 401; with it (query or header) every instance answers"

echo "test-proxy: all checks passed"
