#!/usr/bin/env bash
# The station image's build steps, kept out of the Dockerfile so that they can run (and be
# checked) on machines without a Docker engine: the Dockerfile's builder stage and CI both call
# this script.
#
#   docker/build.sh [build]        build the release binary (with $SWARMLAB_FEATURES, default
#                                  `vision`, whose build deps it installs) and copy it, without
#                                  debug info, to $SWARMLAB_OUT (default: dist/)
#   docker/build.sh runtime-deps   install the packages the runtime image needs
#   docker/build.sh image-host     the registry-less image: the base image from
#                                  docker/base-images.sh, `build` on this host (Debian
#                                  bookworm), then the Dockerfile's runtime stage around
#                                  dist/swarmlab, tagged $SWARMLAB_IMAGE (default swarmlab:latest)
#   docker/build.sh --dry-run ...  print the steps instead of running them
#
# SWARMLAB_FEATURES="" builds the simulated-camera station (no OpenCV, a smaller image).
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
FEATURES="${SWARMLAB_FEATURES-vision}"
IMAGE="${SWARMLAB_IMAGE:-swarmlab:latest}"
# The distribution's client (/usr/bin/docker, which builds with BuildKit without a buildx
# plugin) unless $DOCKER names another.
DOCKER="${DOCKER:-$([ -x /usr/bin/docker ] && echo /usr/bin/docker || echo docker)}"

# curl for the image's HEALTHCHECK, tini as PID 1 (forwards SIGTERM to the station).
RUNTIME_PKGS=(ca-certificates curl tini)
# OpenCV 4.6 runtime libraries of Debian bookworm used by the `vision` feature.
VISION_PKGS=(
    libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-videoio406
    libopencv-calib3d406 libopencv-features2d406 libopencv-flann406 libopencv-contrib406
)

run() {
    echo "+ $*"
    if [ "$DRY" -eq 0 ]; then
        "$@"
    fi
}

has_vision() {
    [[ ",${FEATURES// /,}," == *,vision,* ]]
}

build() {
    local args=(cargo build --release --locked --bin swarmlab)
    if has_vision; then
        run bash scripts/install-vision-deps.sh
    fi
    if [ -n "$FEATURES" ]; then
        args+=(--features "$FEATURES")
    fi
    run "${args[@]}"
    local target_dir="${CARGO_TARGET_DIR:-target}"
    run mkdir -p "$OUT"
    run install -m 0755 "$target_dir/release/swarmlab" "$OUT/swarmlab"
    # The release profile keeps line tables for backtraces; the image does without them.
    if command -v strip >/dev/null; then
        run strip --strip-debug "$OUT/swarmlab"
    fi
}

case "$MODE" in
build)
    build
    ;;
runtime-deps)
    export DEBIAN_FRONTEND=noninteractive
    pkgs=("${RUNTIME_PKGS[@]}")
    if has_vision; then
        pkgs+=("${VISION_PKGS[@]}")
    fi
    run apt-get update -q
    run apt-get install -y -q --no-install-recommends "${pkgs[@]}"
    run apt-get clean
    run find /var/lib/apt/lists -mindepth 1 -delete
    ;;
image-host)
    run env DOCKER="$DOCKER" bash docker/base-images.sh
    OUT=dist build
    run env DOCKER_BUILDKIT=1 "$DOCKER" build -f docker/Dockerfile \
        --build-arg SWARMLAB_BINARY=host --build-arg "SWARMLAB_FEATURES=$FEATURES" \
        -t "$IMAGE" .
    ;;
*)
    echo "usage: docker/build.sh [--dry-run] [build|runtime-deps|image-host]" >&2
    exit 2
    ;;
esac
