#!/usr/bin/env bash
# Real-time soak benchmark (not a CI test): scripts/soak.sh [MINUTES] (default 30).
#
# Runs `swarmlab serve` in real time (20 Hz) with its robots as separate `swarmlab robot-sim`
# processes, SIGKILLs and restarts random robots at random intervals, then stops the station
# with SIGTERM and checks:
#   - no panic in any log;
#   - the station exits within 2 s of SIGTERM, the trial recorded as interrupted;
#   - nothing missing from the recording (metrics.csv and timings.csv ticks contiguous, every
#     file parses; `swarmlab trial check`);
#   - missed ticks (periods without a tick) at most $SOAK_MAX_MISSED (default 0);
#   - every kill seen as a disconnect and every restart as a reconnect.
# It prints tick latency p50/p99/max (clock tick to last robot command sent) and the counts, and
# exits nonzero when a check fails.
#
# Environment: SWARMLAB_BIN (default: build target/release/swarmlab), SOAK_DIR (default: a
# new /tmp directory; kept), SOAK_MAX_MISSED, SOAK_SEED (bash RANDOM seed), SOAK_SET (extra
# space-separated `--set` overrides, e.g. "grid.mesh=64" for a functional run of a debug build).
#
# Note: robot-sim processes are not seen by the station's simulated camera (its ground truth
# is shared in-process only), so here they stay connected but untracked: the station sends
# them `stop` every tick and counts their links; their references stay virtual agents.
set -euo pipefail

MINUTES=${1:-30}
case $MINUTES in '' | *[!0-9.]*)
    echo "usage: $0 [MINUTES]" >&2
    exit 2
    ;;
esac
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN=${SWARMLAB_BIN:-}
if [ -z "$BIN" ]; then
    (cd "$ROOT" && cargo build --release --quiet)
    BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release/swarmlab"
fi
[ -x "$BIN" ] || { echo "soak: no binary at $BIN" >&2; exit 2; }
WORK=${SOAK_DIR:-$(mktemp -d /tmp/swarmlab-soak.XXXXXX)}
mkdir -p "$WORK/logs"
RANDOM=${SOAK_SEED:-$$}
SECONDS_TOTAL=$(awk -v m="$MINUTES" 'BEGIN { printf "%d", m * 60 }')
# sim.duration is nondimensional: dt 0.01 at 20 Hz is 12 units a minute; leave a margin
DURATION=$(awk -v s="$SECONDS_TOTAL" 'BEGIN { printf "%.1f", (s + 120) * 0.2 }')
IDS=(1 2 3 4)
EXTRA=()
for kv in ${SOAK_SET:-}; do EXTRA+=(--set "$kv"); done

declare -A PID
STATION=
cleanup() {
    for id in "${!PID[@]}"; do kill -KILL "${PID[$id]}" 2>/dev/null || true; done
    [ -n "$STATION" ] && kill -KILL "$STATION" 2>/dev/null || true
}
trap cleanup EXIT

echo "soak: $MINUTES min in $WORK"
"$BIN" serve --bind 127.0.0.1:0 \
    --set 'station.listen="127.0.0.1:0"' \
    --set "station.data_root=\"$WORK/data\"" \
    --set station.spawn_sim_robots=false \
    --set station.connect_timeout_s=30.0 \
    --set output.plots=false \
    --set "sim.duration=$DURATION" \
    "${EXTRA[@]}" \
    >"$WORK/logs/station.out" 2>"$WORK/logs/station.err" &
STATION=$!
ROBOT_ADDR=
for _ in $(seq 200); do
    # the station logs `station: robots connect here listen=HOST:PORT` (tracing, text format)
    ROBOT_ADDR=$(sed -n 's/.*station: robots connect here listen=\([^ ]*\).*/\1/p' "$WORK/logs/station.err" | head -n1)
    [ -n "$ROBOT_ADDR" ] && break
    kill -0 "$STATION" 2>/dev/null || { cat "$WORK/logs/station.err" >&2; exit 1; }
    sleep 0.05
done
[ -n "$ROBOT_ADDR" ] || { echo "soak: the station did not start" >&2; exit 1; }

start_robot() {
    # each robot-sim holds only its own key, derived from the station's master secret
    SWARMLAB_ROBOT_KEY=$("$BIN" link key --id "$1" --set "station.data_root=\"$WORK/data\"") \
        "$BIN" robot-sim --id "$1" --station "$ROBOT_ADDR" >>"$WORK/logs/robot-$1.log" 2>&1 &
    PID[$1]=$!
}
for id in "${IDS[@]}"; do start_robot "$id"; done

KILLS=0
END=$((SECONDS + SECONDS_TOTAL))
while [ $SECONDS -lt $END ]; do
    # up for 2 to 20 s, down for 0.5 to 5 s
    sleep "$(awk -v r=$RANDOM 'BEGIN { printf "%.2f", 2 + 18 * r / 32767 }')"
    [ $SECONDS -lt $END ] || break
    kill -0 "$STATION" 2>/dev/null || { echo "soak: the station died" >&2; exit 1; }
    id=${IDS[$((RANDOM % ${#IDS[@]}))]}
    kill -KILL "${PID[$id]}" 2>/dev/null || true
    wait "${PID[$id]}" 2>/dev/null || true
    KILLS=$((KILLS + 1))
    sleep "$(awk -v r=$RANDOM 'BEGIN { printf "%.2f", 0.5 + 4.5 * r / 32767 }')"
    start_robot "$id"
done
sleep 1 # the last restart connects

# SIGTERM: the station must be gone within 2 s
T0=$(date +%s%N)
kill -TERM "$STATION"
EXITED=
while [ $(( ($(date +%s%N) - T0) / 1000000 )) -lt 5000 ]; do
    if ! kill -0 "$STATION" 2>/dev/null; then EXITED=1; break; fi
    sleep 0.02
done
EXIT_MS=$(( ($(date +%s%N) - T0) / 1000000 ))
STATUS=0
wait "$STATION" || STATUS=$?
STATION=

FAIL=0
check() { # check NAME OK DETAIL
    if [ "$2" = 1 ]; then echo "  ok    $1: $3"; else echo "  FAIL  $1: $3"; FAIL=1; fi
}
echo "soak: results"
PANICS=$(cat "$WORK"/logs/*.log "$WORK"/logs/station.* | grep -c 'panicked' || true)
check "panics" "$([ "$PANICS" -eq 0 ] && echo 1)" "$PANICS"
check "exit after SIGTERM" "$([ -n "$EXITED" ] && [ $EXIT_MS -le 2000 ] && [ $STATUS -eq 0 ] && echo 1)" \
    "${EXIT_MS} ms, status $STATUS"
REC=$(find "$WORK/data" -mindepth 1 -maxdepth 1 -type d | head -n1)
[ -n "$REC" ] || { echo "soak: no recording under $WORK/data" >&2; exit 1; }
CHECK=0
"$BIN" trial check "$REC" >"$WORK/check.json" 2>"$WORK/check.err" || CHECK=$?
J=$(cat "$WORK/check.json")
# `trial check` prints one line of JSON; a missing field reads as empty
field() { printf '%s' "$J" | grep -o "$1" | head -n1 || true; }
num() { field "\"$1\":[0-9.e+-]*" | cut -d: -f2; }
inner() { printf '%s' "$(field "\"$1\":{[^}]*}")" | grep -o "\"$2\":[0-9.e+-]*" | cut -d: -f2 || true; }
MTICKS=$(inner metrics ticks)
TTICKS=$(inner timings ticks)
check "recording complete" "$([ $CHECK -eq 0 ] && echo 1)" \
    "metrics.csv ${MTICKS:-?} ticks, timings.csv ${TTICKS:-?} ticks, contiguous $([ $CHECK -eq 0 ] && echo yes || echo no) $(cat "$WORK/check.err")"
MISSED=$(num missed_ticks)
check "missed ticks" "$([ "${MISSED:-1}" -le "${SOAK_MAX_MISSED:-0}" ] && echo 1)" \
    "${MISSED:-?} (allowed ${SOAK_MAX_MISSED:-0})"
INTERRUPTED=$(grep -o '"interrupted": *"[A-Z]*"' "$REC/summary.json" 2>/dev/null | grep -o 'SIG[A-Z]*' || true)
check "trial interrupted" "$([ "$INTERRUPTED" = SIGTERM ] && echo 1)" "${INTERRUPTED:-no summary}"
DISC=$(num robot_disconnected)
CONN=$(num robot_connected)
check "disconnects" "$([ "${DISC:-0}" -eq $KILLS ] && echo 1)" "${DISC:-0} for $KILLS kills"
check "reconnects" "$([ "${CONN:-0}" -eq $((KILLS + ${#IDS[@]})) ] && echo 1)" \
    "${CONN:-0} connections for ${#IDS[@]} robots and $KILLS restarts"
echo "  tick latency (us): p50 $(inner latency_us p50) p99 $(inner latency_us p99) max $(inner latency_us max)"
echo "  recording: $REC; logs: $WORK/logs"
exit $FAIL
