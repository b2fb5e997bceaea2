#!/usr/bin/env bash
# Coverage-guided fuzzing (cargo-fuzz / libFuzzer) of the robot protocol decoder, the
# configuration parser and the snapshot parser, each for a bounded time (default 60 s).
#
# The machines here have only the stable toolchain. cargo-fuzz wants nightly for its -Z flags;
# RUSTC_BOOTSTRAP=1 lets stable rustc accept them, and `--sanitizer none` keeps the build off
# the sanitizer runtimes (the code under test denies `unsafe`, so AddressSanitizer would add
# little). A crash leaves its input under fuzz/artifacts/<target>/ and fails this script.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_EACH="${1:-60}"
if ! command -v cargo-fuzz >/dev/null 2>&1; then
    cargo install --locked cargo-fuzz
fi
export RUSTC_BOOTSTRAP=1
TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}/fuzz"
for t in protocol_decoder config_parser snapshot_parser; do
    echo "== fuzz $t for ${SECONDS_EACH}s"
    log="$(mktemp)"
    rc=0
    cargo fuzz run --sanitizer none --target-dir "$TARGET_DIR" "$t" -- \
        -max_total_time="$SECONDS_EACH" -max_len=2048 >"$log" 2>&1 || rc=$?
    grep -E "^(#[0-9]+ +DONE|Done|SUMMARY)" "$log" || true
    if [ "$rc" -ne 0 ]; then
        tail -n 40 "$log" >&2
        echo "fuzz $t failed (exit $rc); a crash input is under fuzz/artifacts/$t/" >&2
        exit 1
    fi
    rm -f "$log"
done
