#!/usr/bin/env bash
# WebSocket load benchmark (target: 50 concurrent stream clients while the loop holds
# 20 Hz with no missed ticks). Builds the release binary and the load tool, starts
# `swarmlab serve` in real time on a free loopback port with its own data root, connects
# CLIENTS clients to /api/v1/stream for SECONDS, stops the station with SIGTERM and prints, as
# JSON, what the clients received and what the loop did: ticks, overruns (missed ticks) and
# tick latency p50/p99/max from the trial's timings.csv and summary.json.
#
#   scripts/ws-load.sh [SECONDS=60] [CLIENTS=50]
#
# Loopback only. Take figures on an otherwise idle machine.
set -euo pipefail
seconds="${1:-60}"
clients="${2:-50}"
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
target="${CARGO_TARGET_DIR:-$root/target}"

cargo build --release --quiet --bin swarmlab --example ws_load
bin="$target/release/swarmlab"
tool="$target/release/examples/ws_load"
port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
data="$(mktemp -d)"
log="$data/server.log"
# the trial runs longer than the load: (SECONDS + 30) s of ticks at 20 Hz with dt = 0.01
duration="$(python3 -c "print(($seconds + 30) * 20 * 0.01)")"
"$bin" serve --bind "127.0.0.1:$port" --scenarios "$root/config/scenarios" \
  --set "station.data_root=\"$data/trials\"" --set 'station.listen="127.0.0.1:0"' \
  --set "sim.duration=$duration" --log-level warn >"$data/server.out" 2>"$log" &
pid=$!
cleanup() {
  kill -TERM "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  rm -rf "$data"
}
trap cleanup EXIT

base="http://127.0.0.1:$port"
# wait for the trial to run with its four simulated robots
python3 - "$base" <<'PY'
import json, sys, time, urllib.request
base = sys.argv[1]
t0 = time.time()
while True:
    try:
        st = json.load(urllib.request.urlopen(base + "/api/v1/status", timeout=1))
        if st["state"] == "running" and sum(r["connected"] for r in st["robots"]) == len(st["robots"]) and st["tick"] > 20:
            break
    except Exception:
        pass
    if time.time() - t0 > 60:
        sys.exit("the station did not start its trial within 60 s")
    time.sleep(0.2)
PY

fetch() { python3 -c "import sys, urllib.request; sys.stdout.write(urllib.request.urlopen(sys.argv[1], timeout=5).read().decode())" "$1"; }
fetch "$base/metrics" >"$data/before.prom"
"$tool" --url "ws://127.0.0.1:$port/api/v1/stream" --clients "$clients" --seconds "$seconds" >"$data/clients.json"
fetch "$base/metrics" >"$data/after.prom"
fetch "$base/api/v1/status" >"$data/status.json"

kill -TERM "$pid"
wait "$pid" || { echo "swarmlab exited with $?; its log:" >&2; cat "$log" >&2; exit 1; }
trap 'rm -rf "$data"' EXIT

python3 - "$data" "$seconds" "$clients" <<'PY'
import csv, glob, json, os, sys
data, seconds, clients = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
def metrics(name):
    out = {}
    for line in open(os.path.join(data, name)).read().splitlines():
        if line and not line.startswith("#"):
            k, v = line.rsplit(" ", 1)
            out[k] = float(v)
    return out
before, after = metrics("before.prom"), metrics("after.prom")
status = json.load(open(os.path.join(data, "status.json")))
trial = sorted(glob.glob(os.path.join(data, "trials", "*", "summary.json")))
if not trial:
    sys.exit("no summary.json in the recording")
summary = json.load(open(trial[-1]))
rows = list(csv.DictReader(open(os.path.join(os.path.dirname(trial[-1]), "timings.csv"))))
lat = sorted(float(r["latency_us"]) for r in rows)
comp = sorted(float(r["compute_us"]) for r in rows)
def q(v, p):
    return v[min(len(v) - 1, round((len(v) - 1) * p))] if v else 0.0
d = lambda k: after.get(k, 0.0) - before.get(k, 0.0)
report = {
    "seconds": seconds,
    "clients": json.load(open(os.path.join(data, "clients.json"))),
    "loop_during_load": {
        "ticks": d("swarmlab_ticks_total"),
        "expected_ticks": round(seconds * status["target_rate_hz"]),
        "overruns": d("swarmlab_tick_overruns_total"),
        "ws_frames_dropped": d("swarmlab_ws_frames_dropped_total"),
    },
    "trial": {
        "id": summary.get("id"),
        "reason": summary.get("reason"),
        "ticks": summary.get("ticks"),
        "overruns": status.get("overruns"),
        "dropped_ticks": summary.get("dropped_ticks"),
        "tick_latency_us": {"p50": q(lat, 0.5), "p99": q(lat, 0.99), "max": lat[-1] if lat else 0.0},
        "compute_us": {"p50": q(comp, 0.5), "p99": q(comp, 0.99), "max": comp[-1] if comp else 0.0},
    },
}
print(json.dumps(report, indent=2))
PY
