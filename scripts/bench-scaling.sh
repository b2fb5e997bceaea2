#!/usr/bin/env bash
# Tick time against swarm size (N = 1e2 .. 1e6 at d = 2, M = 256) and against mesh size
# (M = 64 .. 512 at d = 2, N = 1e4, and d = 3 at N = 1e4), from `swarmlab bench --json`, plotted
# to docs/scaling.png (matplotlib, installed with pip into target/peer-venv on the first run).
#
#   scripts/bench-scaling.sh [THREADS=2] [OUT=docs/scaling.png]
#
# The raw JSON lines go to OUT with .jsonl in place of .png. Runs at nice -10 where permitted;
# the load average of each run is in its JSON (load_average).
set -euo pipefail
cd "$(dirname "$0")/.."
THREADS=${1:-2}
OUT=${2:-docs/scaling.png}
VENV=target/peer-venv
BIN=${SWARMLAB_BIN:-target/release/swarmlab}
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import matplotlib, numpy" 2>/dev/null; then
    [ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet numpy matplotlib
fi
[ -x "$BIN" ] || cargo build --release --bin swarmlab
NICE=()
if nice -n -10 true 2>/dev/null; then NICE=(nice -n -10); fi
mkdir -p "$(dirname "$OUT")"
RAW=${OUT%.png}.jsonl
: > "$RAW"
run() { # series ticks args...
    local series=$1 ticks=$2
    shift 2
    "${NICE[@]}" "$BIN" bench --threads "$THREADS" --ticks "$ticks" --json "$@" |
        "$VENV/bin/python" -c "import json,sys; d=json.load(sys.stdin); d['series']='$series'; print(json.dumps(d))" >> "$RAW"
    tail -n 1 "$RAW" | "$VENV/bin/python" -c "import json,sys; d=json.load(sys.stdin); print(d['series'], 'd', d['dim'], 'M', d['mesh'], 'N', d['agents'], d['interaction'], 'tick p50', round(d['tick_us']['p50']), 'us, load', d['load_average'])"
}
for n in 100 300 1000 3000 10000 30000 100000 300000 1000000; do
    ticks=$((n >= 300000 ? 30 : n >= 30000 ? 60 : 300))
    run agents "$ticks" --dim 2 --mesh 256 --agents "$n"
done
for m in 64 128 200 256 384 512; do
    run mesh2 100 --dim 2 --mesh "$m" --agents 10000 --interaction mesh
done
for m in 16 24 32 48 64; do
    run mesh3 60 --dim 3 --mesh "$m" --agents 10000 --interaction mesh
done
"$VENV/bin/python" benches/plot_scaling.py "$RAW" "$OUT"
echo "wrote $OUT and $RAW"
