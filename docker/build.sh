#!/usr/bin/env bash
# The station image's build steps, kept out of the Dockerfile so that they can run (and be
# checked) on machines without a Docker engine: the Dockerfile's builder stage and CI both call
# this script.
#
#   docker/build.sh [build]        install the vision build deps, build the release binary and
#                                  copy it to $SWARMLAB_OUT (default: dist/)
#   docker/build.sh runtime-deps   install the shared libraries the runtime image needs
#   docker/build.sh --dry-run ...  print the steps instead of running them
set -euo pipefail

cd "$(dirname "$0")/.."

DRY=0
if [ "${1:-}" = "--dry-run" ]; then
    DRY=1
    shift
fi
MODE="${1:-build}"

# A portable x86-64 baseline (AVX2/FMA) instead of .cargo/config.toml's target-cpu=native:
# the image runs on machines other than the one that built it.
export RUSTFLAGS="${SWARMLAB_RUSTFLAGS:--C target-cpu=x86-64-v3}"
OUT="${SWARMLAB_OUT:-dist}"

# OpenCV 4.6 runtime libraries of Debian bookworm used by the `vision` feature, plus curl for
# the image's HEALTHCHECK and tini as PID 1 (forwards SIGTERM to the station).
RUNTIME_PKGS=(
    ca-certificates curl tini
    libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-videoio406
    libopencv-calib3d406 libopencv-features2d406 libopencv-flann406 libopencv-contrib406
)

run() {
    echo "+ $*"
    if [ "$DRY" -eq 0 ]; then
        "$@"
    fi
}

case "$MODE" in
build)
    run bash scripts/install-vision-deps.sh
    run cargo build --release --features vision --locked --bin swarmlab
    target_dir="${CARGO_TARGET_DIR:-target}"
    run mkdir -p "$OUT"
    run install -m 0755 "$target_dir/release/swarmlab" "$OUT/swarmlab"
    ;;
runtime-deps)
    export DEBIAN_FRONTEND=noninteractive
    run apt-get update -q
    run apt-get install -y -q --no-install-recommends "${RUNTIME_PKGS[@]}"
    run find /var/lib/apt/lists -mindepth 1 -delete
    ;;
*)
    echo "usage: docker/build.sh [--dry-run] [build|runtime-deps]" >&2
    exit 2
    ;;
esac
