#!/usr/bin/env bash
# The image's entrypoint (under tini): every SWARMLAB__<KEY>_FILE variable names a secret file
# (a Docker/Compose secret, a mounted Kubernetes secret) whose content becomes SWARMLAB__<KEY>,
# so that secrets need not sit in the container's environment; then runs swarmlab.
set -euo pipefail

while IFS= read -r var; do
    key="${var%_FILE}"
    file="${!var}"
    if [ -n "${!key:-}" ]; then
        echo "swarmlab-entrypoint: both $key and $var are set; give one" >&2
        exit 2
    fi
    if [ ! -r "$file" ]; then
        echo "swarmlab-entrypoint: $var=$file: not a readable file" >&2
        exit 2
    fi
    value="$(<"$file")" # without its trailing newlines
    export "$key=$value"
    unset "$var"
done < <(compgen -e | grep -E '^SWARMLAB__[A-Z0-9_]+_FILE$' || true)

# SWARMLAB_BIN: the program to run (tests point it elsewhere).
exec "${SWARMLAB_BIN:-/usr/local/bin/swarmlab}" "$@"
