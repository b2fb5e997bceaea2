#!/usr/bin/env bash
# Browser e2e test: builds swarmlab, serves it on a free loopback port, runs the Playwright
# test against Debian's chromium, keeps tests/e2e/artifacts/dashboard.png, stops the server.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
cd "$root"

if [ ! -x /usr/bin/chromium ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
if [ ! -d "$here/node_modules/playwright-core" ]; then
  (cd "$here" && npm install --no-audit --no-fund --silent)
fi

cargo build --quiet --bin swarmlab
bin="${CARGO_TARGET_DIR:-$root/target}/debug/swarmlab"
port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
data="$(mktemp -d)"
mkdir -p "$here/artifacts"
# the actor station with its 4 simulated robots, idle: the test starts the trial
"$bin" serve --idle --bind "127.0.0.1:$port" --scenarios "$root/config/scenarios" \
  --set "station.data_root=\"$data\"" --set 'station.listen="127.0.0.1:0"' >"$here/artifacts/server.log" 2>&1 &
pid=$!
cleanup() {
  kill -INT "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  rm -rf "$data"
}
trap cleanup EXIT

for _ in $(seq 1 100); do
  if python3 -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:$port/api/v1/health', timeout=1)" 2>/dev/null; then
    break
  fi
  sleep 0.1
done

cd "$here"
SWARMLAB_URL="http://127.0.0.1:$port" node --test dashboard.test.mjs
echo "screenshot: $here/artifacts/dashboard.png"
