#!/usr/bin/env bash
# Throughput and latency of 1, 2 and 3 locus-server instances behind nginx (the
# shipped deploy/nginx/locus.conf), and of one instance without the proxy, under the
# same `locus load`, on loopback. Prints one row per run: delivered frames/s, p50 and
# p99 latency, and the CPU time per frame of the servers and of nginx (from
# /proc/PID/stat), so the scaling on a host with more cores can be computed.
#
# Direct and proxied runs of one instance alternate ROUNDS times (so a noisy
# neighbour on a shared machine hits both alike), then a summary gives the median of
# each and the ratio proxied / direct of frames/s, p50 and p99: what the proxy adds.
#   bash deploy/bench-proxy.sh [FIELDS] [ROBOTS_PER_FIELD] [RATE_HZ] [SECONDS] [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
fields=${1:-60}
robots=${2:-5}
rate=${3:-30}
duration=${4:-10}
rounds=${5:-3}

# shellcheck source=deploy/nginx/loopback.sh
source deploy/nginx/loopback.sh
loopback_setup bench-proxy
stop_all() {
  stop_started
  pids=()
  sleep 0.3
}
trap 'stop_all; rm -rf "$work"' EXIT
# CPU seconds (user + system) of the processes given, children included.
cpu_s() { python3 - "$@" <<'PY'
import os, sys
tick = os.sysconf("SC_CLK_TCK")
total = 0
for pid in sys.argv[1:]:
    try:
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        total += sum(int(x) for x in f[11:15])  # utime stime cutime cstime
    except FileNotFoundError:
        pass
print(total / tick)
PY
}
# nginx's master and its workers.
nginx_pids() {
  [[ -f "$work/nginx/nginx.pid" ]] || return 0
  local master
  master=$(cat "$work/nginx/nginx.pid")
  echo "$master" $({ pgrep -P "$master" || true; } | tr "\n" " ")
}

run_setup() { # NAME INSTANCES PROXY(yes|no)
  local name=$1 n=$2 proxied=$3 ports=() url
  for ((i = 0; i < n; i++)); do
    ports+=("$(free_port)")
    "$server" --listen "127.0.0.1:${ports[$i]}" --config deploy/cluster.toml --data-dir none --http none >"$work/s$i.log" 2>&1 &
    pids+=($!)
  done
  url="http://127.0.0.1:${ports[0]}"
  if [[ $proxied == yes ]]; then
    local pp
    pp=$(free_port)
    # The monitor's server block is not measured here (the instances serve no HTTP).
    nginx_prefix "$work/nginx" "127.0.0.1:$pp" "127.0.0.1:$(free_port)" \
      "${ports[*]/#/127.0.0.1:}" "${ports[*]/#/127.0.0.1:}"
    nginx -p "$work/nginx" -c "$work/nginx/locus.conf"
    url="http://127.0.0.1:$pp"
  fi
  for _ in $(seq 1 100); do "$locus" health --server "$url" --connect-timeout 0.2 >/dev/null 2>&1 && break; sleep 0.1; done
  local ng servers0 nginx0
  ng=$(nginx_pids)
  servers0=$(cpu_s "${pids[@]}")
  nginx0=$(cpu_s $ng)
  "$locus" load --server "$url" --fields "$fields" --robots-per-field "$robots" --rate "$rate" \
    --duration "$duration" --json >"$work/load.json"
  local servers1 nginx1
  servers1=$(cpu_s "${pids[@]}")
  nginx1=$(cpu_s $ng)
  python3 - "$work/load.json" "$name" "$servers0" "$servers1" "$nginx0" "$nginx1" "$work/runs.tsv" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
name = sys.argv[2]
s0, s1, n0, n1 = map(float, sys.argv[3:7])
frames = max(r["frames"], 1)
print(f"| {name} | {r['frames_per_s']:.0f} | {r['latency_p50_us']/1000:.1f} | {r['latency_p99_us']/1000:.1f} "
      f"| {1e6*(s1-s0)/frames:.0f} | {1e6*(n1-n0)/frames:.0f} | {r['errors']} |")
with open(sys.argv[7], "a") as out:
    out.write(f"{name}\t{r['frames_per_s']}\t{r['latency_p50_us']}\t{r['latency_p99_us']}\n")
PY
  stop_all
}

offered=$(python3 -c "print(int($fields * $robots * $rate))")
echo "locus load --fields $fields --robots-per-field $robots --rate $rate --duration $duration ($offered frames/s offered), $(nproc) cores"
echo
echo "| setup | frames/s | p50 ms | p99 ms | server CPU µs/frame | nginx CPU µs/frame | errors |"
echo "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"
for ((round = 1; round <= rounds; round++)); do
  run_setup "1 instance, direct" 1 no
  run_setup "1 instance behind nginx" 1 yes
done
run_setup "2 instances behind nginx" 2 yes
run_setup "3 instances behind nginx" 3 yes

echo
python3 - "$work/runs.tsv" "$rounds" <<'PY'
import statistics, sys
runs = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
def median(name, col):
    return statistics.median(float(r[col]) for r in runs if r[0] == name)
d, p = "1 instance, direct", "1 instance behind nginx"
print(f"direct vs proxied, 1 instance, median of {sys.argv[2]} alternating runs each:")
print()
print("| | direct | behind nginx | proxied / direct |")
print("| --- | ---: | ---: | ---: |")
for label, col, scale in (("frames/s", 1, 1), ("p50 ms", 2, 1e-3), ("p99 ms", 3, 1e-3)):
    a, b = median(d, col) * scale, median(p, col) * scale
    fmt = "{:.0f}" if col == 1 else "{:.2f}"
    print(f"| {label} | {fmt.format(a)} | {fmt.format(b)} | {b / a:.2f} |")
PY
