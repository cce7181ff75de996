#!/usr/bin/env bash
# What the monitor's routing through nginx (deploy/nginx/locus.conf, second server
# block) costs: three locus-server instances with their HTTP side, nginx with the
# shipped config, FIELDS fields created through the proxy; then the same HTTP requests
# directly to the instance that holds the field and through the proxy:
#   - the field listing (direct: one instance's; proxied: all instances' in one answer),
#   - one field's world (/api/fields/ID/world; proxied: tried on the instances in turn
#     until the field's instance answers),
#   - opening a field's SSE feed until its first world event.
# Prints p50 and p99 in ms of each, direct and proxied, and their ratio. Loopback only.
#   bash deploy/bench-monitor-proxy.sh [FIELDS] [REQUESTS]
set -euo pipefail
cd "$(dirname "$0")/.."
fields=${1:-30}
requests=${2:-300}

# shellcheck source=deploy/nginx/loopback.sh
source deploy/nginx/loopback.sh
loopback_setup bench-monitor-proxy
trap 'stop_started; rm -rf "$work"' EXIT

grpc=() http=()
for i in 0 1 2; do
  grpc+=("127.0.0.1:$(free_port)")
  http+=("127.0.0.1:$(free_port)")
  "$server" --listen "${grpc[$i]}" --config deploy/cluster.toml --data-dir none --http "${http[$i]}" >"$work/s$i.log" 2>&1 &
  pids+=($!)
done
proxy="127.0.0.1:$(free_port)"
monitor="127.0.0.1:$(free_port)"
nginx_prefix "$work/nginx" "$proxy" "$monitor" "${grpc[*]}" "${http[*]}"
nginx -p "$work/nginx" -c "$work/nginx/locus.conf"
for a in "${grpc[@]}" "$proxy"; do
  for _ in $(seq 1 100); do "$locus" health --server "http://$a" --connect-timeout 0.2 >/dev/null 2>&1 && break; sleep 0.1; done
done
for i in $(seq -w 1 "$fields"); do "$locus" create-field "bench-$i" --server "http://$proxy" >/dev/null; done
cluster=$(printf 'http://%s,' "${grpc[@]}")
"$locus" fields --cluster "${cluster%,}" --json >"$work/cluster.json"

python3 - "$work/cluster.json" "$monitor" "$requests" "${grpc[*]}" "${http[*]}" <<'PY'
import http.client, json, statistics, sys, time
rows, monitor, requests = json.load(open(sys.argv[1])), sys.argv[2], int(sys.argv[3])
http_of = dict(zip((f"http://{g}" for g in sys.argv[4].split()), sys.argv[5].split()))
owner = {r["field_id"]: http_of[r["server"]] for r in rows if r["field_id"].startswith("bench-")}
ids = sorted(owner)
conns = {}
def get(host, path):
    c = conns.get(host) or conns.setdefault(host, http.client.HTTPConnection(host, timeout=10))
    t = time.perf_counter()
    c.request("GET", path)
    r = c.getresponse()
    body = r.read()
    assert r.status == 200, (host, path, r.status, body[:200])
    return time.perf_counter() - t, body
def first_event(host, path):
    c = http.client.HTTPConnection(host, timeout=10)
    t = time.perf_counter()
    c.request("GET", path)
    r = c.getresponse()
    assert r.status == 200, (host, path, r.status)
    while not r.readline().startswith(b"data:"):
        pass
    dt = time.perf_counter() - t
    c.close()
    return dt
def stats(samples):
    s = sorted(samples)
    return statistics.median(s) * 1e3, s[min(len(s) - 1, int(0.99 * len(s)))] * 1e3
out = []
d, p = [], []
for k in range(requests):  # direct and proxied alternate
    d.append(get(owner[ids[0]], "/api/fields")[0])
    dt, body = get(monitor, "/api/fields")
    p.append(dt)
listed = sum(len(i["fields"]) for i in json.loads(body)["instances"])
out.append((f"field listing (direct: 1 instance; proxied: {listed} fields of 3)", d, p))
d, p = [], []
for k in range(requests):
    f = ids[k % len(ids)]
    d.append(get(owner[f], f"/api/fields/{f}/world")[0])
    p.append(get(monitor, f"/api/fields/{f}/world")[0])
out.append(("a field's world", d, p))
d, p = [], []
for k in range(max(requests // 10, 10)):
    f = ids[k % len(ids)]
    d.append(first_event(owner[f], f"/api/fields/{f}/feed"))
    p.append(first_event(monitor, f"/api/fields/{f}/feed"))
out.append(("opening a field's feed, to its first world", d, p))
print(f"{len(ids)} fields on 3 instances, {requests} requests each (feeds: {len(d)}), direct and proxied alternating")
print()
print("| request | direct p50 ms | proxied p50 ms | ratio | direct p99 ms | proxied p99 ms | ratio |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
for name, d, p in out:
    (d50, d99), (p50, p99) = stats(d), stats(p)
    print(f"| {name} | {d50:.2f} | {p50:.2f} | {p50 / d50:.1f} | {d99:.2f} | {p99:.2f} | {p99 / d99:.1f} |")
PY
