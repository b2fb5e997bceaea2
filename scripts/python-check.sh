#!/usr/bin/env bash
# The Python package end to end, as a researcher gets it: a fresh venv under /tmp, `pip install
# ./python` (maturin builds the extension in release; its time is printed), the pytest suite
# (python/tests, against the CLI binary cargo built: the reference, and `swarmlab serve` for the
# Station client), then the worked example's script and notebook (nbclient) driving a real
# `swarmlab serve` on a free port, and the binding's benchmark script once (a smoke run: its
# figures mean nothing on a loaded machine).
#
#   scripts/python-check.sh            PYTHON=python3.12 scripts/python-check.sh
#
# Needs python3 with venv (installs Debian's python3-venv when it is missing) and the registry.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PY="${PYTHON:-python3}"
WORK=$(mktemp -d /tmp/swarmlab-python-check.XXXXXX)
SERVE_PID=""
cleanup() {
    if [ -n "$SERVE_PID" ]; then kill "$SERVE_PID" 2>/dev/null || true; wait "$SERVE_PID" 2>/dev/null || true; fi
    rm -rf "$WORK"
}
trap cleanup EXIT
log() { echo "python-check: $*" >&2; }

if ! "$PY" -m venv "$WORK/venv" >/dev/null 2>&1; then
    log "no venv module: installing python3-venv"
    apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
    "$PY" -m venv "$WORK/venv"
fi
VPY="$WORK/venv/bin/python"
"$VPY" -m pip install --quiet --upgrade pip

log "cargo build --bin swarmlab (the reference CLI; built already by cargo test)"
cargo build --quiet --bin swarmlab
export SWARMLAB_BIN="${CARGO_TARGET_DIR:-$REPO/target}/debug/swarmlab"

T0=$(date +%s)
"$VPY" -m pip install --quiet "./python[test]"
T1=$(date +%s)
log "pip install ./python[test]: $((T1 - T0)) s (the extension built in release)"

log "pytest python/tests"
# from outside python/, so that `import swarmlab` is the installed package, not the source tree
(cd "$WORK" && "$VPY" -m pytest -q -p no:cacheprovider "$REPO/python/tests")

PORT=$("$VPY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
TOKEN="python-check-token-$$"
mkdir -p "$WORK/serve"
(cd "$WORK/serve" && SWARMLAB__HTTP__TOKEN="$TOKEN" exec "$SWARMLAB_BIN" serve --idle \
    --bind "127.0.0.1:$PORT" --set 'station.listen="127.0.0.1:0"' --log-level warn) &
SERVE_PID=$!
export SWARMLAB_URL="http://127.0.0.1:$PORT" SWARMLAB_TOKEN="$TOKEN" SWARMLAB_REPO="$REPO"
for _ in $(seq 1 300); do
    "$VPY" -c "import requests, sys; sys.exit(0 if requests.get('$SWARMLAB_URL/api/v1/health', timeout=1).ok else 1)" \
        2>/dev/null && break
    sleep 0.2
done

log "examples/python/sweep_kp.py against $SWARMLAB_URL"
"$VPY" examples/python/sweep_kp.py --out "$WORK/example"
test -s "$WORK/example/ebar-vs-kp.png"

log "examples/python/sweep_kp.ipynb (nbclient)"
"$VPY" - <<'PYEOF'
import nbclient
import nbformat

path = "examples/python/sweep_kp.ipynb"
nb = nbformat.read(path, as_version=4)
client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                 resources={"metadata": {"path": "examples/python"}})
client.execute()
errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
          if o.get("output_type") == "error"]
assert not errors, errors
print(f"{path}: {sum(c.cell_type == 'code' for c in nb.cells)} code cells ran")
PYEOF

log "examples/python: the gradient and Lloyd laws against continuification (short trials)"
"$VPY" examples/python/gradient_law.py --duration 0.3 --out "$WORK/gradient"
test -s "$WORK/gradient/gradient-law.png"
"$VPY" examples/python/lloyd_coverage.py --duration 0.3 --out "$WORK/lloyd"
test -s "$WORK/lloyd/lloyd-coverage.png"

log "scripts/bench-python.py (smoke run with the debug CLI; figures need an idle machine and the release CLI)"
"$VPY" scripts/bench-python.py --cli "$SWARMLAB_BIN" --ticks 20 --rounds 2 >/dev/null
log "all passed"
