#!/usr/bin/env bash
# The README's test command: installs what the end-to-end tests drive when it is
# missing (each block says which test needs it), then runs every test of the workspace.
# Extra arguments go to `cargo test` (e.g. `bash scripts/test.sh -p locus-server`).
set -euo pipefail
cd "$(dirname "$0")/.."

# apt packages: installed only when missing, so a second run is quick.
need_apt=()
# (tests that drive a Debian program add `command -v X || need_apt+=(pkg)` here)
# tests/tests/monitor.rs: headless Chromium driven over WebDriver.
command -v chromium >/dev/null || need_apt+=(chromium)
command -v chromedriver >/dev/null || need_apt+=(chromium-driver)
if ((${#need_apt[@]})); then
  echo "== installing ${need_apt[*]}"
  SUDO=""
  [[ $(id -u) -eq 0 ]] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi

# Python packages the tests call through python3.
need_pip=()
# (tests that read files with a Python package add `python3 -c 'import X' || need_pip+=(X)` here)
# tests/tests/recording.rs reads recordings with tests/read_recording.py.
python3 -c 'import mcap' 2>/dev/null || need_pip+=(mcap)
python3 -c 'import mcap_protobuf' 2>/dev/null || need_pip+=(mcap-protobuf-support)
if ((${#need_pip[@]})); then
  echo "== pip install ${need_pip[*]}"
  python3 -m pip install --quiet "${need_pip[@]}"
fi

cargo test --workspace --no-fail-fast "$@"
