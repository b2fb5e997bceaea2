#!/usr/bin/env bash
# Browser e2e test: builds swarmlab (debug), serves it twice on free loopback ports (an open
# station and one with a bearer token and a protected stream), runs the Playwright tests
# against Debian's chromium, keeps the screenshots under tests/e2e/artifacts/, stops both.
# E2E_STRICT=1 fails the features a station reports as not available instead of checking
# that the dashboard says so. The station-lost test starts (and kills) a third station itself
# from SWARMLAB_BIN.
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
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
port="$(free_port)"
tport="$(free_port)"
data="$(mktemp -d)"
tdata="$(mktemp -d)"
mkdir -p "$here/artifacts"
# the actor station with its 4 simulated robots, idle: the tests start the trials
"$bin" serve --idle --bind "127.0.0.1:$port" --scenarios "$root/config/scenarios" \
  --set "station.data_root=\"$data\"" --set 'station.listen="127.0.0.1:0"' >"$here/artifacts/server.log" 2>&1 &
pid=$!
SWARMLAB__HTTP__TOKEN=e2e-secret-token-0123 SWARMLAB__HTTP__PROTECT_STREAM=true \
  "$bin" serve --idle --bind "127.0.0.1:$tport" --scenarios "$root/config/scenarios" \
  --set "station.data_root=\"$tdata\"" --set 'station.listen="127.0.0.1:0"' >"$here/artifacts/server-token.log" 2>&1 &
tpid=$!
cleanup() {
  kill -INT "$pid" "$tpid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  wait "$tpid" 2>/dev/null || true
  rm -rf "$data" "$tdata"
}
trap cleanup EXIT

for p in "$port" "$tport"; do
  for _ in $(seq 1 150); do
    if python3 -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:$p/api/v1/health', timeout=1)" 2>/dev/null; then
      break
    fi
    sleep 0.1
  done
done

cd "$here"
SWARMLAB_URL="http://127.0.0.1:$port" SWARMLAB_TOKEN_URL="http://127.0.0.1:$tport" SWARMLAB_TOKEN=e2e-secret-token-0123 \
  SWARMLAB_TOKEN_LOG="$here/artifacts/server-token.log" SWARMLAB_BIN="$bin" SWARMLAB_SCENARIOS="$root/config/scenarios" \
  node --test --test-concurrency=1 dashboard.test.mjs operator.test.mjs
echo "screenshots: $here/artifacts/*.png"
