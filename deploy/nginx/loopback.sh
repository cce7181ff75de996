# Sourced by deploy/test-proxy.sh, bench-proxy.sh and bench-monitor-proxy.sh: the
# release binaries and a scratch directory, a free loopback port, the shipped
# deploy/nginx/locus.conf as it is in a scratch prefix with a run's own instances and
# listen addresses in its included files, and stopping what a run started.

# A free loopback port for a listener started later. Below the kernel's ephemeral range
# (32768 and up on Linux), so no outgoing connection (the run's own clients, other
# tests) can take it between this check and the listener's bind, and never one the
# run handed out before (listed in $work/ports.used).
free_port() {
  python3 - "${work:?loopback_setup first}/ports.used" <<'PY'
import random, socket, sys
path = sys.argv[1]
try:
    used = set(open(path).read().split())
except FileNotFoundError:
    used = set()
for _ in range(1000):
    port = random.randrange(20000, 32000)
    if str(port) in used:
        continue
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        continue
    finally:
        s.close()
    open(path, "a").write(f"{port}\n")
    print(port)
    break
else:
    sys.exit("no free loopback port in 20000-31999")
PY
}

# nginx_prefix DIR GRPC_LISTEN MONITOR_LISTEN "GRPC_HOST:PORT..." "HTTP_HOST:PORT..."
# Writes DIR/locus.conf and its includes (the instances in the same order in both
# lists); run it with `nginx -p DIR -c DIR/locus.conf`.
nginx_prefix() {
  local dir=$1 listen=$2 monitor_listen=$3 grpc=$4 http=$5 a
  mkdir -p "$dir/tmp"
  cp deploy/nginx/locus.conf "$dir/locus.conf"
  for a in $grpc; do echo "server $a max_fails=0;"; done >"$dir/locus-servers.conf"
  echo "listen $listen http2;" >"$dir/locus-listen.conf"
  # shellcheck disable=SC2086 # one argument per instance
  bash deploy/nginx/monitor-instances.sh $http >"$dir/locus-monitor-servers.conf"
  echo "listen $monitor_listen;" >"$dir/locus-monitor-listen.conf"
}

# The release binaries, built if needed, and a scratch directory; `stop_started` ends
# the instances in pids[] and the nginx of $work/nginx. $1 names the script in errors.
loopback_setup() {
  command -v nginx >/dev/null || { echo "$1: nginx is not installed (apt-get install nginx)" >&2; exit 1; }
  cargo build --release -q -p locus-server -p locus-client
  server=./target/release/locus-server
  locus=./target/release/locus
  work=$(mktemp -d)
  pids=()
}
stop_started() {
  local p master=""
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  [[ -f "$work/nginx/nginx.pid" ]] && master=$(cat "$work/nginx/nginx.pid")
  [[ -n $master ]] && kill "$master" 2>/dev/null || true
  wait 2>/dev/null || true
  # nginx is no child of ours (it daemonizes): wait until it has exited.
  for _ in $(seq 1 50); do
    [[ -n $master ]] && kill -0 "$master" 2>/dev/null || break
    sleep 0.1
  done
}
