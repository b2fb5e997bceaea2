#!/usr/bin/env bash
# A real Slurm run of `swarmlab sweep --slurm --submit`. Installs Debian's slurm-wlm and munge
# when missing (apt-get update first), starts a one-node cluster on this machine (munged on its
# own socket, slurmctld and slurmd with a minimal slurm.conf, all state under a temp dir),
# submits a 2 x 2 sweep as an array job, waits for it (bounded), runs `sweep collect`, checks
# the 4 rows and prints one JSON line. Stops only the daemons it started, also on failure.
#
# Needs root (apt, and slurmd runs jobs as SlurmdUser root). Uses $SWARMLAB_BIN if set (e.g.
# target/release/swarmlab), else the debug binary that `cargo test` builds (already built when
# .ci/run gets here).
# Environment: SLURM_CHECK_TIMEOUT (s, default 240) bounds the wait for the array;
# SLURM_CHECK_KEEP=1 keeps the temp dir.
set -euo pipefail
cd "$(dirname "$0")/.."
T0=$(date +%s.%N)
TIMEOUT=${SLURM_CHECK_TIMEOUT:-240}
WORK=""
PIDS=()
JOB=""
STAGE="start"

elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }

PRINTED=0
json_fail() {
  PRINTED=1
  printf '{"ok":false,"stage":"%s","reason":"%s"}\n' "$STAGE" "$1"
}

cleanup() {
  local rc=$?
  if [[ -n "$JOB" ]] && command -v scancel >/dev/null; then scancel "$JOB" 2>/dev/null || true; fi
  # stop what this script started, newest first
  for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
    kill "${PIDS[$i]}" 2>/dev/null || true
  done
  for p in "${PIDS[@]}"; do
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$p" 2>/dev/null || true
  done
  if [[ $rc -ne 0 && $PRINTED == 0 ]]; then json_fail "a command failed (exit $rc)"; fi
  if [[ $rc -ne 0 && -n "$WORK" ]]; then
    for f in "$WORK"/log/*.log "$WORK"/sweep/slurm/*.out; do
      [[ -f "$f" ]] && { echo "--- $f" >&2; tail -n 20 "$f" >&2; }
    done
  fi
  if [[ -n "$WORK" && "${SLURM_CHECK_KEEP:-0}" != 1 ]]; then rm -rf "$WORK"; fi
  exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT TERM

if [[ $(id -u) -ne 0 ]]; then
  json_fail "needs root (apt-get, slurmd as SlurmdUser root)"
  exit 1
fi

STAGE="install"
T_INSTALL=$(date +%s.%N)
missing=()
command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch >/dev/null ||
  missing+=(slurm-wlm)
command -v munged >/dev/null || missing+=(munge)
if ((${#missing[@]})); then
  echo "slurm-check: installing ${missing[*]}" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi
INSTALL_S=$(elapsed "$T_INSTALL")

STAGE="build"
if [[ -n "${SWARMLAB_BIN:-}" ]]; then
  BIN=$SWARMLAB_BIN
else
  # the binary `cargo test` builds (same features, so after the tests this is a no-op; a plain
  # `cargo build` would compile the dependencies again without the dev-dependencies' features)
  cargo test --quiet --no-run --test sweep >&2
  BIN=target/debug/swarmlab
fi
BIN=$(readlink -f "$BIN")

STAGE="cluster"
WORK=$(mktemp -d /tmp/slurm-check.XXXXXX)
chmod 0755 "$WORK" # the munge socket's directory must be searchable
mkdir -p "$WORK"/state/ctld "$WORK"/state/d "$WORK"/run "$WORK"/log
HOST=$(hostname -s)
CPUS=$(nproc)
free_port() {
  local p
  for _ in $(seq 100); do
    p=$(shuf -i 20000-45000 -n 1)
    if command -v ss >/dev/null && ss -Htln "sport = :$p" | grep -q .; then continue; fi
    echo "$p"
    return
  done
  return 1
}
CTLD_PORT=$(free_port)
SLURMD_PORT=$(free_port)
while [[ $SLURMD_PORT == "$CTLD_PORT" ]]; do SLURMD_PORT=$(free_port); done

# munge: the system key if there is one, else a new key of our own; our own munged and socket
KEY=/etc/munge/munge.key
if [[ ! -r $KEY ]]; then
  KEY=$WORK/munge.key
  dd if=/dev/urandom of="$KEY" bs=1024 count=1 status=none
fi
chmod 0600 "$KEY" 2>/dev/null || true
SOCK=$WORK/munge.sock
munged --foreground --force --key-file="$KEY" --socket="$SOCK" \
  --pid-file="$WORK/run/munged.pid" --seed-file="$WORK/munge.seed" \
  --log-file="$WORK/log/munged.log" 2>>"$WORK/log/munged.log" &
PIDS+=($!)
for _ in $(seq 50); do [[ -S $SOCK ]] && break; sleep 0.1; done
[[ -S $SOCK ]] || { json_fail "munged did not start"; exit 1; }

CONF=$WORK/slurm.conf
cat >"$CONF" <<EOF
ClusterName=swarmlab-check
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$SOCK
CredType=cred/munge
StateSaveLocation=$WORK/state/ctld
SlurmdSpoolDir=$WORK/state/d
SlurmctldPidFile=$WORK/run/slurmctld.pid
SlurmdPidFile=$WORK/run/slurmd.pid
SlurmctldLogFile=$WORK/log/slurmctld.log
SlurmdLogFile=$WORK/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS State=UNKNOWN
PartitionName=check Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$CONF
slurmctld -D -f "$CONF" 2>>"$WORK/log/slurmctld.log" &
PIDS+=($!)
slurmd -D -f "$CONF" -N "$HOST" 2>>"$WORK/log/slurmd.log" &
PIDS+=($!)
STATE=""
for _ in $(seq 120); do
  STATE=$(sinfo -h -n "$HOST" -o %T 2>/dev/null || true)
  [[ $STATE == idle* ]] && break
  sleep 0.5
done
[[ $STATE == idle* ]] || { json_fail "the node did not come up (state: ${STATE:-none})"; exit 1; }
SLURM_VERSION=$(sinfo --version | awk '{print $2}')

STAGE="submit"
T_SWEEP=$(date +%s.%N)
OUT=$WORK/sweep
"$BIN" sweep config/scenarios/monomodal-regulation.toml \
  --vary control.kp=10,20 --vary density.bandwidth=0.3,0.4 \
  --set sim.duration=0.5 --set grid.mesh=32 --set agents.count=30 --set output.plots=false \
  --out "$OUT" --slurm --slurm-opt=--time=00:05:00 --slurm-opt=--cpus-per-task=1 --submit >&2
JOB=$(cat "$OUT/slurm/job-id")

STAGE="wait"
DEADLINE=$(($(date +%s) + TIMEOUT))
while squeue -h -j "$JOB" -o %i 2>/dev/null | grep -q .; do
  if (($(date +%s) > DEADLINE)); then
    json_fail "array job $JOB not finished after ${TIMEOUT} s"
    exit 1
  fi
  sleep 1
done
JOB_DONE=$JOB
JOB=""

STAGE="collect"
"$BIN" sweep collect "$OUT" >&2
ROWS=$(tail -n +2 "$OUT/sweep.csv" | wc -l)
DONE=$(tail -n +2 "$OUT/sweep.csv" | awk -F, '$NF == "done"' | wc -l)
LOGS=$(grep -l "done in" "$OUT"/slurm/"${JOB_DONE}"_*.out 2>/dev/null | wc -l)
SWEEP_S=$(elapsed "$T_SWEEP")
TOTAL_S=$(elapsed "$T0")
OK=false
PRINTED=1
if [[ $ROWS -eq 4 && $DONE -eq 4 && $LOGS -eq 4 ]]; then OK=true; fi
printf '{"ok":%s,"job":"%s","rows":%d,"done":%d,"task_logs":%d,"slurm":"%s","node":"%s","cpus":%d,"binary":"%s","install_s":%s,"sweep_s":%s,"total_s":%s,"load":"%s"}\n' \
  "$OK" "$JOB_DONE" "$ROWS" "$DONE" "$LOGS" "$SLURM_VERSION" "$HOST" "$CPUS" \
  "${BIN#"$PWD"/}" "$INSTALL_S" "$SWEEP_S" "$TOTAL_S" "$(cut -d' ' -f1-3 /proc/loadavg)"
$OK
