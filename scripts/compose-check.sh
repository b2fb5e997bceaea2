#!/usr/bin/env bash
# Builds the station image and runs compose.yaml for real, checking it from the host:
#   health      the station container becomes healthy and serves the dashboard and
#               /api/v1/health on the published port
#   robots      the four robot-sim containers connect over the compose network
#   auth        ... authenticated, each with its own key: robot 3's key is refused for robot 2,
#               robot 4's key given as a key file (robot-sim --key-file) is accepted
#   closed_loop the robot containers are observed and steered: from a trial's recording on the
#               volume, every robot was commanded in >= 90 % of the ticks, moved >= 0.1 m and
#               tracked its reference (median tracking error within 0.02 m of the in-process
#               reference), final E within 1.5 points of the same scenario and seed run with
#               the station's own simulated robots (`trial run --robots 4` in the image)
#   trial       a trial started over REST completes, its recording is on the named volume and
#               `swarmlab trial check` passes on it
#   kill        a robot container killed mid-trial is lost (robot_lost), restarted it is found
#               (robot_found) and steered again (commands and motion after it is found)
#   netcut      `docker network disconnect` of a robot is survived the same way
#   down        `docker compose down` (SIGTERM) stops the station within 2 s, exit status 0,
#               and leaves a readable recording of the interrupted trial
#   user_ports  the station runs as the non-root user and listens on the documented ports only
#               (7400 robots, 7401 pose streams, 8080 API)
#   image       the image's size (reported; fails only if it cannot be inspected)
#   lab_config  `swarmlab config check` of the lab profile's resolved configuration
# The last line printed is one JSON object with each check's result; the exit status is 1 if
# any check failed (2 when the setup itself failed).
#
# Installs docker.io, docker-compose and debootstrap when missing, starts dockerd when none
# runs (and stops only the one it started), creates the base image locally when absent
# (docker/base-images.sh) and builds the image from a host release build
# (docker/build.sh image-host; SWARMLAB_FEATURES, default empty: the simulated-camera image).
# The debootstrap tarball, the base image and the cargo build are reused by later runs.
set -uo pipefail
cd "$(dirname "$0")/.."
START=$(date +%s.%N)

WORK=$(mktemp -d /tmp/swarmlab-compose-check.XXXXXX)
PROJECT="${SWARMLAB_CHECK_PROJECT:-swarmlab-check}"
IMAGE="${SWARMLAB_IMAGE:-swarmlab:latest}"
export SWARMLAB_IMAGE="$IMAGE"
export SWARMLAB_FEATURES="${SWARMLAB_FEATURES-}"
CHECKS="$WORK/checks.jsonl"
: >"$CHECKS"
STARTED_DOCKERD=""
UP=0
BUILD_S=null

log() { echo "compose-check: $*" >&2; }
# Debian's python3 (with PyYAML, a docker-compose dependency) when there, else the first one.
PY=python3
[ -x /usr/bin/python3 ] && PY=/usr/bin/python3

# record NAME OK(true|false) DETAIL-JSON
record() {
    printf '{"name":"%s","ok":%s,"detail":%s}\n' "$1" "$2" "${3:-null}" >>"$CHECKS"
    if [ "$2" = true ]; then log "PASS $1 $3"; else log "FAIL $1 $3"; fi
}

# A JSON string of its argument.
jstr() { "$PY" -c 'import json,sys; print(json.dumps(sys.argv[1]))' "$1"; }

# jfile FILE: the file's JSON document, compact, else its last lines as a JSON string.
jfile() {
    "$PY" - "$1" <<'EOF'
import json, sys
t = open(sys.argv[1]).read()
try:
    print(json.dumps(json.loads(t), separators=(",", ":")))
except ValueError:
    print(json.dumps("\n".join(t.splitlines()[-5:])))
EOF
}

# jcheck FILE: the essentials of a `swarmlab trial check` report (its JSON), else jfile.
jcheck() {
    "$PY" - "$1" <<'EOF' 2>/dev/null || jfile "$1"
import json, sys
r = json.load(open(sys.argv[1]))
s = r.get("summary") or {}
print(json.dumps({"ticks": r["metrics"]["ticks"], "torn": r["torn"],
                  "missed_ticks": r["missed_ticks"], "events": r["events"],
                  "reason": s.get("reason"), "interrupted": s.get("interrupted")},
                 separators=(",", ":")))
EOF
}

# jget EXPR: evaluates a Python expression over the JSON document `d` read from stdin.
jget() { "$PY" -c 'import json,sys; d=json.load(sys.stdin); print(eval(sys.argv[1]))' "$1"; }

summary() {
    local rc=$1
    "$PY" - "$CHECKS" "$START" "$BUILD_S" "$IMAGE_MB" "$rc" <<'EOF'
import json, sys, time
checks = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
start, build, image_mb, rc = float(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])
ok = rc == 0 and bool(checks) and all(c["ok"] for c in checks)
print(json.dumps({
    "ok": ok,
    "checks": {c["name"]: {"ok": c["ok"], "detail": c["detail"]} for c in checks},
    "image_mb": None if image_mb == "null" else float(image_mb),
    "build_s": None if build == "null" else float(build),
    "total_s": round(time.time() - start, 1),
    "loadavg": open("/proc/loadavg").read().split()[:3],
}, separators=(",", ":")))
EOF
}

IMAGE_MB=null

cleanup() {
    if [ "$UP" -eq 1 ]; then
        UP=0
        compose down -v --remove-orphans >"$WORK/down-cleanup.log" 2>&1 || true
    fi
    "$DOCKER" rm -f -v "$PROJECT-intruder" >/dev/null 2>&1 || true
    if [ -n "$STARTED_DOCKERD" ]; then
        log "stopping the dockerd it started (pid $STARTED_DOCKERD)"
        kill "$STARTED_DOCKERD" 2>/dev/null || true
        for _ in $(seq 1 40); do kill -0 "$STARTED_DOCKERD" 2>/dev/null || break; sleep 0.5; done
        STARTED_DOCKERD=""
    fi
}

fail_setup() {
    record setup false "$(jstr "$1")"
    cleanup
    summary 2
    exit 2
}

# --- packages, engine -------------------------------------------------------------------------
missing=()
command -v dockerd >/dev/null || missing+=(docker.io)
command -v docker-compose >/dev/null || missing+=(docker-compose)
command -v debootstrap >/dev/null || missing+=(debootstrap)
command -v python3 >/dev/null || missing+=(python3)
command -v curl >/dev/null || missing+=(curl)
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    { apt-get update -q && apt-get install -o DPkg::Lock::Timeout=600 -y -q "${missing[@]}"; } \
        >"$WORK/apt.log" 2>&1 || { tail -n 20 "$WORK/apt.log" >&2; DOCKER=docker fail_setup "apt-get install ${missing[*]} failed"; }
fi
# Debian's client matches Debian's engine and builds with BuildKit without a buildx plugin.
if [ -z "${DOCKER:-}" ]; then
    if [ -x /usr/bin/docker ]; then DOCKER=/usr/bin/docker; else DOCKER=docker; fi
fi
export DOCKER
compose() { docker-compose -p "$PROJECT" -f compose.yaml "$@"; }

trap 'cleanup' EXIT
trap 'exit 130' INT TERM
log "logs in $WORK"
if ! "$DOCKER" info >/dev/null 2>&1; then
    log "starting dockerd"
    dockerd >"$WORK/dockerd.log" 2>&1 &
    STARTED_DOCKERD=$!
    for _ in $(seq 1 60); do
        "$DOCKER" info >/dev/null 2>&1 && break
        kill -0 "$STARTED_DOCKERD" 2>/dev/null || break
        sleep 0.5
    done
    "$DOCKER" info >/dev/null 2>&1 || { tail -n 20 "$WORK/dockerd.log" >&2; fail_setup "dockerd did not come up"; }
fi

# --- image ------------------------------------------------------------------------------------
# SWARMLAB_CHECK_IMAGE_READY=1: check the image $SWARMLAB_IMAGE as it is, without building it.
if [ "${SWARMLAB_CHECK_IMAGE_READY:-0}" = 1 ]; then
    log "checking $IMAGE as it is (not built)"
else
    b0=$(date +%s.%N)
    bash docker/build.sh image-host >"$WORK/build.log" 2>&1 || {
        tail -n 30 "$WORK/build.log" >&2
        fail_setup "docker/build.sh image-host failed (log $WORK/build.log)"
    }
    BUILD_S=$("$PY" -c "import time; print(round(time.time() - $b0, 1))")
    log "image built in $BUILD_S s"
fi

size=$("$DOCKER" image inspect -f '{{.Size}}' "$IMAGE" 2>/dev/null)
if [ -n "$size" ]; then
    IMAGE_MB=$("$PY" -c "print(round($size / 1e6, 1))")
    record image true "{\"bytes\":$size,\"features\":$(jstr "$SWARMLAB_FEATURES")}"
else
    record image false '"cannot inspect the image"'
fi

# --- up ---------------------------------------------------------------------------------------
rand() { od -An -N16 -tx1 /dev/urandom | tr -d ' \n'; }
export SWARMLAB_MASTER_SECRET SWARMLAB_ROBOT_KEY_1 SWARMLAB_ROBOT_KEY_2 SWARMLAB_ROBOT_KEY_3 SWARMLAB_ROBOT_KEY_4
export SWARMLAB_API_TOKEN
SWARMLAB_MASTER_SECRET=$(rand)
SWARMLAB_API_TOKEN=$(rand)
# each robot container gets only its own key, derived from the master by the image's `link key`
for i in 1 2 3 4; do
    printf -v "SWARMLAB_ROBOT_KEY_$i" '%s' "$("$DOCKER" run --rm -e SWARMLAB__LINK__MASTER_SECRET="$SWARMLAB_MASTER_SECRET" "$IMAGE" link key --id "$i")"
done
SWARMLAB_HTTP_PORT=$("$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
export SWARMLAB_HTTP_PORT
BASE="http://127.0.0.1:$SWARMLAB_HTTP_PORT"
API="$BASE/api/v1"

compose down -v --remove-orphans >/dev/null 2>&1 || true
UP=1
compose up -d --no-build >"$WORK/up.log" 2>&1 || { cat "$WORK/up.log" >&2; fail_setup "compose up failed"; }
cid() { compose ps -q "$1"; }
STATION=$(cid station)
[ -n "$STATION" ] || fail_setup "no station container after compose up"
NET=$("$DOCKER" inspect -f '{{range $k, $_ := .NetworkSettings.Networks}}{{$k}}{{end}}' "$STATION")
VOLUME=$("$DOCKER" inspect -f '{{range .Mounts}}{{if eq .Destination "/var/lib/swarmlab/data"}}{{.Name}}{{end}}{{end}}' "$STATION")
log "station $STATION on network $NET, data volume $VOLUME, API $API"

# The image with the data volume at /data (read-only): `onvol trial check /data/ID` runs
# swarmlab, `onvol_raw ls /data` another program.
onvol() { "$DOCKER" run --rm -v "$VOLUME:/data:ro" "$IMAGE" "$@"; }
onvol_raw() { "$DOCKER" run --rm -v "$VOLUME:/data:ro" --entrypoint "$1" "$IMAGE" "${@:2}"; }

# --- health -----------------------------------------------------------------------------------
health=""
for _ in $(seq 1 90); do
    health=$("$DOCKER" inspect -f '{{.State.Health.Status}}' "$STATION" 2>/dev/null)
    [ "$health" = healthy ] && break
    sleep 1
done
h_body=$(curl -fsS "$API/health" 2>/dev/null)
presets=$(curl -fsS "$API/scenarios" 2>/dev/null | jget 'len(d)' 2>/dev/null || echo 0)
dash=$(curl -fsS "$BASE/" 2>/dev/null | grep -ci '<html' || true)
if [ "$health" = healthy ] && [ "$(echo "$h_body" | jget 'd["status"]' 2>/dev/null)" = ok ] &&
    [ "$dash" -ge 1 ] && [ "$presets" -ge 1 ]; then
    record health true "{\"container\":\"$health\",\"port\":$SWARMLAB_HTTP_PORT,\"health\":$h_body,\"scenario_presets\":$presets}"
else
    record health false "{\"container\":$(jstr "$health"),\"health\":$(jstr "$h_body"),\"dashboard_html\":$dash,\"scenario_presets\":$presets}"
fi

# robot_state ID -> "true"/"false" (connected) or "absent"
robot_state() {
    curl -fsS "$API/robots" 2>/dev/null |
        jget "next((str(r['connected']).lower() for r in d if r['id']=='$1'), 'absent')" 2>/dev/null || echo error
}
# wait_robot ID true|false TIMEOUT_S: seconds it took, or nothing on timeout
wait_robot() {
    local t0 now
    t0=$(date +%s.%N)
    while :; do
        if [ "$(robot_state "$1")" = "$2" ]; then
            "$PY" -c "import time; print(round(time.time() - $t0, 2))"
            return 0
        fi
        now=$(date +%s.%N)
        "$PY" -c "import sys; sys.exit(0 if $now - $t0 < $3 else 1)" || return 1
        sleep 0.2
    done
}
connected_count() {
    curl -fsS "$API/robots" 2>/dev/null | jget 'sum(1 for r in d if r["connected"])' 2>/dev/null || echo 0
}

# --- robots -----------------------------------------------------------------------------------
n=0
for _ in $(seq 1 60); do
    n=$(connected_count)
    [ "$n" = 4 ] && break
    sleep 1
done
robots_json=$(curl -fsS "$API/robots" 2>/dev/null || echo null)
if [ "$n" = 4 ]; then
    record robots true "{\"connected\":4,\"network\":\"$NET\"}"
else
    record robots false "{\"connected\":$n,\"robots\":$robots_json}"
fi

# --- auth: the robots' secret is needed; a robot with a wrong one is refused ------------------
metric() {
    curl -fsS "$BASE/metrics" 2>/dev/null | awk -v k="$1" '$1==k {print $2; f=1} END {if (!f) print 0}'
}
refused0=$(metric 'swarmlab_protocol_rejected_total{reason="auth_failed"}')
"$DOCKER" run -d --name "$PROJECT-intruder" --network "$NET" \
    -e SWARMLAB_ROBOT_KEY="$SWARMLAB_ROBOT_KEY_3" "$IMAGE" \
    robot-sim --id 2 --station station:7400 --no-poses >/dev/null 2>&1
refused=$refused0
for _ in $(seq 1 20); do
    refused=$(metric 'swarmlab_protocol_rejected_total{reason="auth_failed"}')
    "$PY" -c "import sys; sys.exit(0 if float('$refused') > float('$refused0') else 1)" && break
    sleep 0.5
done
"$DOCKER" rm -f -v "$PROJECT-intruder" >/dev/null 2>&1
# Its own key from a mounted key file (robot-sim --key-file; no pose stream, so the camera
# keeps observing the compose robot 4): accepted, replacing the compose robot 4's link (which then takes it back).
printf '%s\n' "$SWARMLAB_ROBOT_KEY_4" >"$WORK/robot_key"
chown 10001 "$WORK/robot_key" && chmod 0400 "$WORK/robot_key"
replaced0=$(metric swarmlab_robot_replaced_total)
"$DOCKER" run -d --name "$PROJECT-intruder" --network "$NET" \
    -v "$WORK/robot_key:/run/secrets/robot_key:ro" "$IMAGE" \
    robot-sim --id 4 --station station:7400 --key-file /run/secrets/robot_key --no-poses >/dev/null 2>&1
replaced=$replaced0
for _ in $(seq 1 20); do
    replaced=$(metric swarmlab_robot_replaced_total)
    "$PY" -c "import sys; sys.exit(0 if float('$replaced') > float('$replaced0') else 1)" && break
    sleep 0.5
done
"$DOCKER" rm -f -v "$PROJECT-intruder" >/dev/null 2>&1
refused_file=$(metric 'swarmlab_protocol_rejected_total{reason="auth_failed"}')
n_after=0
for _ in $(seq 1 20); do
    n_after=$(connected_count)
    [ "$n_after" = 4 ] && break
    sleep 0.5
done
secret_in_image=$("$DOCKER" image inspect -f '{{range .Config.Env}}{{println .}}{{end}}' "$IMAGE" | grep -c -E 'SECRET|TOKEN' || true)
detail="{\"auth_failed_before\":$refused0,\"auth_failed_after_wrong\":$refused,\"auth_failed_after_file\":$refused_file,\"replaced_by_file_secret\":$("$PY" -c "print(float('$replaced') - float('$replaced0'))"),\"connected_after\":$n_after,\"secrets_in_image_env\":$secret_in_image}"
if "$PY" -c "import sys; sys.exit(0 if float('$refused') > float('$refused0') and float('$replaced') > float('$replaced0') and float('$refused_file') == float('$refused') else 1)" &&
    [ "$n_after" = 4 ] && [ "$secret_in_image" = 0 ]; then
    record auth true "$detail"
else
    record auth false "$detail"
fi

# --- trial with a killed robot and a cut network -------------------------------------------------
auth_hdr="Authorization: Bearer $SWARMLAB_API_TOKEN"
# start_trial SIM_DURATION -> the trial id (the defaults, sim.dt = 0.01: ticks = 100 x duration,
# 20 per second of wall-clock time)
start_trial() {
    curl -sS -X POST -H "$auth_hdr" -H 'content-type: application/json' \
        -d "{\"inline\":{},\"overrides\":[\"sim.duration=$1\"]}" "$API/trials" >"$WORK/start.out" 2>&1
    jget 'd["id"]' <"$WORK/start.out" 2>/dev/null
}
trial_state() { curl -fsS "$API/trials/$1" 2>/dev/null | jget 'd["state"]' 2>/dev/null; }

# start_scenario NAME SIM_DURATION -> the trial id (a preset with its duration overridden)
start_scenario() {
    curl -sS -X POST -H "$auth_hdr" -H 'content-type: application/json' \
        -d "{\"scenario\":\"$1\",\"overrides\":[\"sim.duration=$2\"]}" "$API/trials" >"$WORK/start.out" 2>&1
    jget 'd["id"]' <"$WORK/start.out" 2>/dev/null
}
# wait_ended ID TIMEOUT_S -> the trial's last state
wait_ended() {
    local state=""
    for _ in $(seq 1 "$2"); do
        state=$(trial_state "$1")
        case $state in finished | completed | stopped | failed | interrupted) break ;; esac
        sleep 1
    done
    echo "$state"
}
# fetch ID DIR: the recording of trial ID, copied from the volume into DIR
fetch() {
    mkdir -p "$2"
    onvol_raw tar -C "/data/$1" -cf - . 2>/dev/null | tar -C "$2" -xf - 2>/dev/null
}

# --- closed loop: the robot containers observed and steered, against the in-process reference ---
CL_SCENARIO=monomodal-regulation
CL_DURATION=4
CL=$(start_scenario "$CL_SCENARIO" "$CL_DURATION")
if [ -z "$CL" ]; then
    record closed_loop false "$(jstr "POST /api/v1/trials failed: $(cat "$WORK/start.out")")"
else
    log "closed-loop trial $CL started"
    cl_state=$(wait_ended "$CL" 180)
    fetch "$CL" "$WORK/closed-loop"
    # the same scenario and seed with the station's own simulated robots (lockstep, in process)
    mkdir -p "$WORK/reference" && chown 10001 "$WORK/reference"
    "$DOCKER" run --rm -v "$WORK/reference:/ref" "$IMAGE" trial run \
        "/etc/swarmlab/scenarios/$CL_SCENARIO.toml" --out /ref/run --robots 4 \
        --set "sim.duration=$CL_DURATION" --quiet >"$WORK/reference.log" 2>&1
    ref_rc=$?
    cl_detail=$("$PY" - "$WORK/closed-loop" "$WORK/reference/run" "$cl_state" "$ref_rc" <<'EOF'
import csv, json, os, statistics, sys
rec, ref, state, ref_rc = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])

def load(d):
    def rows(name):
        p = os.path.join(d, name)
        return list(csv.DictReader(open(p))) if os.path.exists(p) else []
    cmds, tracks = {}, {}
    for r in rows("commands.csv"):
        cmds.setdefault(int(r["robot"]), []).append(float(r["tracking_error_m"]))
    for r in rows("positions.csv"):
        if r["kind"] == "robot":
            tracks.setdefault(int(r["index"]), []).append((float(r["x_m"]), float(r["y_m"])))
    try:
        e = json.load(open(os.path.join(d, "summary.json")))["final_ebar_pct"]
    except (OSError, ValueError, KeyError):
        e = None
    return len(rows("metrics.csv")), cmds, tracks, e

def reach(t):
    return max((((x - t[0][0]) ** 2 + (y - t[0][1]) ** 2) ** 0.5 for x, y in t), default=0.0)

def med(v):
    return round(statistics.median(v), 4) if v else None

ticks, cmds, tracks, e = load(rec)
_, ref_cmds, _, ref_e = load(ref)
robots, ok = {}, state in ("finished", "completed") and ref_rc == 0 and ticks > 0
for i in (1, 2, 3, 4):
    n, m, rm = len(cmds.get(i, [])), med(cmds.get(i, [])), med(ref_cmds.get(i, []))
    moved = round(reach(tracks.get(i, [])), 3)
    good = n >= 0.9 * ticks and moved >= 0.1 and m is not None and rm is not None and m <= rm + 0.02
    ok = ok and good
    robots[i] = {"commanded": n, "moved_m": moved, "median_tracking_error_m": m,
                 "in_process_median_m": rm, "ok": good}
ok = ok and e is not None and ref_e is not None and abs(e - ref_e) <= 1.5
print(json.dumps({"ok": ok, "state": state, "ticks": ticks, "final_ebar_pct": e,
                  "in_process_final_ebar_pct": ref_e, "robots": robots}, separators=(",", ":")))
EOF
)
    if [ "$(echo "$cl_detail" | jget 'd["ok"]' 2>/dev/null)" = True ]; then
        record closed_loop true "$cl_detail"
    else
        record closed_loop false "{\"id\":\"$CL\",\"detail\":${cl_detail:-null},\"reference\":$(jstr "$(tail -n3 "$WORK/reference.log")")}"
    fi
fi

TRIAL=$(start_trial 7)
if [ -z "$TRIAL" ]; then
    record trial false "$(jstr "POST /api/v1/trials failed: $(cat "$WORK/start.out")")"
else
    log "trial $TRIAL started"
    sleep 3
    # kill: SIGKILL the container, then start it again
    R2=$(cid robot-2)
    "$DOCKER" kill "$R2" >/dev/null
    lost_s=$(wait_robot 2 false 10)
    # the restart policy (unless-stopped) may have restarted it already
    restarted_by=engine
    if [ "$("$DOCKER" inspect -f '{{.State.Running}}' "$R2")" != true ]; then
        restarted_by=check
        "$DOCKER" start "$R2" >/dev/null
    fi
    found_s=$(wait_robot 2 true 20)
    # netcut: take robot 3 off the compose network, then back
    R3=$(cid robot-3)
    "$DOCKER" network disconnect "$NET" "$R3"
    cut_lost_s=$(wait_robot 3 false 20)
    "$DOCKER" network connect --alias robot-3 "$NET" "$R3"
    [ "$("$DOCKER" inspect -f '{{.State.Running}}' "$R3")" = true ] || "$DOCKER" start "$R3" >/dev/null
    cut_found_s=$(wait_robot 3 true 30)

    state=""
    for _ in $(seq 1 180); do
        state=$(trial_state "$TRIAL")
        case $state in finished | completed) break ;; esac
        sleep 1
    done
    files=$(onvol_raw ls "/data/$TRIAL" 2>/dev/null | tr '\n' ' ')
    onvol trial check "/data/$TRIAL" >"$WORK/trial-check.json" 2>"$WORK/trial-check.err"
    check_rc=$?
    # connects and disconnects are in links.jsonl, the tracking handovers in events.jsonl
    onvol_raw cat "/data/$TRIAL/links.jsonl" "/data/$TRIAL/events.jsonl" >"$WORK/events.jsonl" 2>/dev/null
    # lost then found, for one robot, in the recording's events
    lost_found() {
        "$PY" - "$WORK/events.jsonl" "$1" <<'EOF'
import json, sys
seq = []
for line in open(sys.argv[1]):
    try:
        e = json.loads(line)
    except ValueError:
        continue
    # the link's disconnect/connect; robot_lost/robot_found when a camera tracks the robot
    kind = {"robot_disconnected": "lost", "robot_lost": "lost",
            "robot_connected": "found", "robot_found": "found"}.get(e.get("event"))
    if kind and str((e.get("detail") or {}).get("robot")) == sys.argv[2]:
        seq.append(e["event"])
lost = [i for i, k in enumerate(seq) if k in ("robot_disconnected", "robot_lost")]
ok = bool(lost) and any(k in ("robot_connected", "robot_found") for k in seq[lost[0]:])
print(json.dumps(seq))
sys.exit(0 if ok else 1)
EOF
    }
    ev2=$(lost_found 2)
    ev2_ok=$?
    # steered again: robot_lost, then robot_found, then commands and motion of the robot
    fetch "$TRIAL" "$WORK/kill-trial"
    steered=$("$PY" - "$WORK/kill-trial" 2 <<'EOF'
import csv, json, os, sys
d, rid = sys.argv[1], sys.argv[2]
def rows(name):
    p = os.path.join(d, name)
    return list(csv.DictReader(open(p))) if os.path.exists(p) else []
p = os.path.join(d, "events.jsonl")
ev = [json.loads(l) for l in open(p) if l.strip()] if os.path.exists(p) else []
mine = [e for e in ev if str((e.get("detail") or {}).get("robot")) == rid]
lost = next((e["tick"] for e in mine if e["event"] == "robot_lost"), None)
found = next((e["tick"] for e in mine if e["event"] == "robot_found" and lost is not None and e["tick"] > lost), None)
after = [r for r in rows("commands.csv") if r["robot"] == rid and found is not None and int(r["tick"]) > found]
track = [(float(r["x_m"]), float(r["y_m"])) for r in rows("positions.csv")
         if r["kind"] == "robot" and r["index"] == rid and found is not None and int(r["tick"]) > found]
moved = max((((x - track[0][0]) ** 2 + (y - track[0][1]) ** 2) ** 0.5 for x, y in track), default=0.0)
ok = lost is not None and found is not None and len(after) >= 20 and moved > 0.01
print(json.dumps({"lost_tick": lost, "found_tick": found, "commands_after": len(after),
                  "moved_after_m": round(moved, 3), "ok": ok}, separators=(",", ":")))
sys.exit(0 if ok else 1)
EOF
)
    steered_ok=$?
    ev3=$(lost_found 3)
    ev3_ok=$?
    reason=$(jcheck "$WORK/trial-check.json" | jget 'd["reason"]' 2>/dev/null)
    if { [ "$state" = finished ] || [ "$state" = completed ]; } && [ "$check_rc" -eq 0 ] && [ "$reason" = completed ] &&
        [[ "$files" == *events.jsonl* ]]; then
        record trial true "{\"id\":\"$TRIAL\",\"volume\":\"$VOLUME\",\"files\":$(jstr "$files"),\"trial_check\":$(jcheck "$WORK/trial-check.json")}"
    else
        record trial false "{\"id\":\"$TRIAL\",\"state\":$(jstr "$state"),\"files\":$(jstr "$files"),\"trial_check_rc\":$check_rc,\"err\":$(jstr "$(tail -n3 "$WORK/trial-check.err")")}"
    fi
    # detail LOST_S FOUND_S EVENTS [MORE]: the check's JSON detail
    detail() { echo "{\"lost_after_s\":${1:-null},\"found_after_s\":${2:-null},\"events\":$3${4:+,$4}}"; }
    if [ -n "$lost_s" ] && [ -n "$found_s" ] && [ "$ev2_ok" -eq 0 ] && [ "$steered_ok" -eq 0 ]; then
        ok=true
    else
        ok=false
    fi
    record kill "$ok" "$(detail "$lost_s" "$found_s" "${ev2:-null}" "\"restarted_by\":\"$restarted_by\",\"steered_again\":${steered:-null}")"
    if [ -n "$cut_lost_s" ] && [ -n "$cut_found_s" ] && [ "$ev3_ok" -eq 0 ]; then
        record netcut true "$(detail "$cut_lost_s" "$cut_found_s" "$ev3")"
    else
        record netcut false "$(detail "$cut_lost_s" "$cut_found_s" "${ev3:-null}")"
    fi
fi

# --- user and ports -----------------------------------------------------------------------------
uid=$("$DOCKER" exec "$STATION" id -u 2>/dev/null)
# the station process's real and effective uid (PID 1 is tini, its child the station)
proc_uid=$("$DOCKER" exec "$STATION" sh -c 'for p in /proc/[0-9]*; do
    [ "$(cat $p/comm 2>/dev/null)" = swarmlab ] && awk "/^Uid:/ {print \$2\",\"\$3}" $p/status; done' 2>/dev/null | head -n1)
# TCP ports the station process listens on: its sockets' inodes (/proc/PID/fd) among the
# LISTEN (0A) entries of /proc/net/tcp{,6} (the engine's DNS resolver in the same network
# namespace is not the station's)
listening=$("$DOCKER" exec "$STATION" sh -c 'for p in /proc/[0-9]*; do
    [ "$(cat $p/comm 2>/dev/null)" = swarmlab ] && readlink $p/fd/*; done; echo "== net";
    cat /proc/net/tcp /proc/net/tcp6 2>/dev/null' |
    "$PY" -c 'import re, sys
fds, net = sys.stdin.read().split("== net", 1)
inodes = set(re.findall(r"socket:\[(\d+)\]", fds))
ports = {int(f[1].split(":")[1], 16) for f in (l.split() for l in net.splitlines())
         if len(f) > 9 and f[3] == "0A" and f[9] in inodes}
print(" ".join(map(str, sorted(ports))))')
published=$("$DOCKER" port "$STATION" | tr '\n' ';')
exposed=$("$DOCKER" image inspect -f '{{range $p, $_ := .Config.ExposedPorts}}{{$p}} {{end}}' "$IMAGE" | sed 's/ $//')
if [ -n "$uid" ] && [ "$uid" != 0 ] && [ "$proc_uid" = "$uid,$uid" ] && [ "$listening" = "7400 7401 8080" ] &&
    [ "$exposed" = "7400/tcp 7401/tcp 8080/tcp" ] && [ "$published" = "8080/tcp -> 127.0.0.1:$SWARMLAB_HTTP_PORT;" ]; then
    ok=true
else
    ok=false
fi
record user_ports "$ok" "{\"uid\":$(jstr "$uid"),\"station_uid\":$(jstr "$proc_uid"),\"listening\":$(jstr "$listening"),\"exposed\":$(jstr "$exposed"),\"published\":$(jstr "$published")}"

# --- down: SIGTERM mid-trial ----------------------------------------------------------------------
TRIAL2=$(start_trial 30)
if [ -z "$TRIAL2" ]; then
    record down false "$(jstr "POST /api/v1/trials failed: $(cat "$WORK/start.out")")"
else
    sleep 4
    since=$(date +%s)
    compose down >"$WORK/down.log" 2>&1
    down_rc=$?
    until_t=$(($(date +%s) + 1))
    "$DOCKER" events --since "$since" --until "$until_t" --filter "container=$STATION" \
        --format '{{json .}}' >"$WORK/events-docker.jsonl" 2>/dev/null
    stop=$("$PY" - "$WORK/events-docker.jsonl" <<'EOF'
import json, sys
kill_t = die_t = code = None
sigs = []
for line in open(sys.argv[1]):
    e = json.loads(line)
    a = e.get("Actor", {}).get("Attributes", {})
    if e.get("Action") == "kill":
        sigs.append(a.get("signal"))
        if kill_t is None:
            kill_t = e["timeNano"]
    elif e.get("Action") == "die":
        die_t, code = e["timeNano"], a.get("exitCode")
s = None if kill_t is None or die_t is None else round((die_t - kill_t) / 1e9, 3)
print(json.dumps({"stop_s": s, "exit_code": code, "signals": sigs}))
EOF
)
    onvol trial check "/data/$TRIAL2" >"$WORK/trial-check2.json" 2>"$WORK/trial-check2.err"
    check2_rc=$?
    # readable: every file parses and the ticks are there, even if the trial was cut short
    readable=$(onvol_raw ls "/data/$TRIAL2" 2>/dev/null | tr '\n' ' ')
    if [ "$down_rc" -eq 0 ] && echo "$stop" | jget '0 if d["stop_s"] is not None and d["stop_s"] <= 2.0 and d["exit_code"] == "0" and d["signals"] == ["15"] else 1' |
        grep -qx 0 && [ "$check2_rc" -eq 0 ] &&
        [ "$(jcheck "$WORK/trial-check2.json" | jget 'd["interrupted"]' 2>/dev/null)" = SIGTERM ]; then
        ok=true
    else
        ok=false
    fi
    record down "$ok" "{\"trial\":\"$TRIAL2\",\"sigterm_to_exit\":$stop,\"files\":$(jstr "$readable"),\"trial_check_rc\":$check2_rc,\"trial_check\":$(jcheck "$WORK/trial-check2.json"),\"err\":$(jstr "$(tail -n3 "$WORK/trial-check2.err")")}"
fi

# --- the lab profile's resolved configuration -------------------------------------------------------
compose --profile lab config >"$WORK/lab.yaml" 2>"$WORK/lab.err"
lab_rc=$?
"$PY" - "$WORK/lab.yaml" >"$WORK/lab.args" <<'EOF'
import sys, yaml
s = yaml.safe_load(open(sys.argv[1]))["services"]["station-lab"]
env = s.get("environment") or {}
if isinstance(env, list):
    env = dict(e.split("=", 1) for e in env)
cmd = s["command"]
cmd = cmd if isinstance(cmd, list) else cmd.split()
for k, v in env.items():
    print("-e")
    print(f"{k}={v}")
print(cmd[1])  # serve FILE: the scenario file the lab station loads
EOF
mapfile -t lab_args <"$WORK/lab.args"
if [ "$lab_rc" -eq 0 ] && [ "${#lab_args[@]}" -ge 1 ]; then
    lab_file="${lab_args[-1]}"
    unset 'lab_args[-1]'
    "$DOCKER" run --rm "${lab_args[@]}" "$IMAGE" config check "$lab_file" >"$WORK/lab-check.out" 2>&1
    rc=$?
    if [ "$rc" -eq 0 ]; then ok=true; else ok=false; fi
    record lab_config "$ok" "{\"file\":\"$lab_file\",\"rc\":$rc,\"output\":$(jstr "$(tail -n5 "$WORK/lab-check.out")")}"
else
    record lab_config false "$(jstr "compose --profile lab config failed: $(tail -n3 "$WORK/lab.err")")"
fi

cleanup
trap - EXIT
if grep -q '"ok":false' "$CHECKS"; then
    summary 1
    exit 1
fi
summary 0
