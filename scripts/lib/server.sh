# Sourced by the scripts that need a server of their own: start_server BIN LOG [ARGS…]
# starts BIN/locus-server on a free loopback port (no HTTP side, in memory, plus ARGS),
# sets `server` to its pid and `addr` to the address it logged, or prints the log and
# exits when it did not start within 10 s; stop_server stops it (if any) and waits.
start_server() {
  local bin="$1" log="$2"
  shift 2
  "$bin/locus-server" --listen 127.0.0.1:0 --http none --data-dir none --color never "$@" \
    >"$log" 2>&1 &
  server=$!
  addr=""
  for _ in $(seq 1 100); do
    addr="$(sed -n 's/.*locus-server listening addr=\([0-9.:]*\).*/\1/p' "$log" | head -n 1)"
    [[ -n "$addr" ]] && return 0
    sleep 0.1
  done
  echo "server did not start:"
  cat "$log"
  exit 1
}

stop_server() {
  if [[ -n "${server:-}" ]]; then
    kill "$server" 2>/dev/null || true
    wait "$server" 2>/dev/null || true
    server=""
  fi
}
