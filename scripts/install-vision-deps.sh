#!/usr/bin/env bash
# Install the system packages needed to build swarmlab with `--features vision`:
# OpenCV 4.x (with the contrib aruco module) and clang/libclang for the opencv
# crate's binding generator. Idempotent: packages already installed are skipped.
set -euo pipefail

PKGS=(libopencv-dev libopencv-contrib-dev clang libclang-dev)

missing=()
for p in "${PKGS[@]}"; do
    if ! dpkg -s "$p" >/dev/null 2>&1; then
        missing+=("$p")
    fi
done

if [ "${#missing[@]}" -eq 0 ]; then
    echo "install-vision-deps: all packages already installed (${PKGS[*]})"
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi

echo "install-vision-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
