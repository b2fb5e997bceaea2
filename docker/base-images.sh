#!/usr/bin/env bash
# Creates the runtime base image `debian:bookworm-slim` locally for a site without a container
# registry: debootstrap (minbase) of Debian bookworm, imported with `docker import` and tagged
# under the name docker/Dockerfile uses. Does nothing when the image is already present.
#
#   docker/base-images.sh            create what is missing
#   docker/base-images.sh --force    re-import even when present
#
# The Debian mirror is $SWARMLAB_DEBIAN_MIRROR, else the host's own apt source for Debian
# (/etc/apt/sources.list.d/*.sources or /etc/apt/sources.list). The debootstrap tree is cached
# as a tarball in $SWARMLAB_CACHE (default ~/.cache/swarmlab) so that a second run, or a second
# step of one CI run, imports without downloading.
#
# The builder base `rust:1-bookworm` is not created: no Rust toolchain can be installed without
# the network, so registry-less sites build the binary on the host instead
# (docker/build.sh image-host). Needs root (debootstrap) and a running Docker engine.
set -euo pipefail

# The distribution's client (/usr/bin/docker, which builds with BuildKit without a buildx
# plugin) unless $DOCKER names another.
DOCKER="${DOCKER:-$([ -x /usr/bin/docker ] && echo /usr/bin/docker || echo docker)}"
RUNTIME_IMAGE="${SWARMLAB_RUNTIME_IMAGE:-debian:bookworm-slim}"
SUITE=bookworm
CACHE="${SWARMLAB_CACHE:-${HOME:-/root}/.cache/swarmlab}"
TARBALL="$CACHE/debian-$SUITE-minbase.tar"
FORCE=0
[ "${1:-}" = "--force" ] && FORCE=1

# The first Debian archive URI the host's apt uses (deb822 .sources first, then one-line lists).
host_mirror() {
    local f uri
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        uri=$(awk 'tolower($1)=="uris:" {for (i=2;i<=NF;i++) print $i}' "$f" |
            grep -E '/debian/?$' | head -n1 || true)
        [ -n "$uri" ] && { echo "$uri"; return; }
    done
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        uri=$(awk '$1=="deb" {for (i=2;i<=NF;i++) if ($i ~ /^[a-z]+:\/\//) {print $i; break}}' "$f" |
            grep -E '/debian/?$' | head -n1 || true)
        [ -n "$uri" ] && { echo "$uri"; return; }
    done
}

if [ "$FORCE" -eq 0 ] && "$DOCKER" image inspect "$RUNTIME_IMAGE" >/dev/null 2>&1; then
    echo "base-images: $RUNTIME_IMAGE present"
    exit 0
fi

if [ ! -s "$TARBALL" ]; then
    MIRROR="${SWARMLAB_DEBIAN_MIRROR:-$(host_mirror)}"
    if [ -z "$MIRROR" ]; then
        echo "base-images: no Debian mirror: set SWARMLAB_DEBIAN_MIRROR (no Debian source in /etc/apt)" >&2
        exit 1
    fi
    command -v debootstrap >/dev/null || {
        echo "base-images: debootstrap is not installed (apt-get install debootstrap)" >&2
        exit 1
    }
    mkdir -p "$CACHE"
    root=$(mktemp -d "$CACHE/rootfs.XXXXXX")
    trap 'rm -rf "$root"' EXIT
    echo "base-images: debootstrap --variant=minbase $SUITE from $MIRROR"
    start=$(date +%s)
    debootstrap --variant=minbase "$SUITE" "$root" "$MIRROR" >"$CACHE/debootstrap.log" 2>&1 || {
        tail -n 20 "$CACHE/debootstrap.log" >&2
        echo "base-images: debootstrap failed (log: $CACHE/debootstrap.log)" >&2
        exit 1
    }
    # Like the official slim image: no documentation, manuals or translations (now or from
    # packages installed later, keeping the copyright files), no package lists or caches.
    cat >"$root/etc/dpkg/dpkg.cfg.d/docker-slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/groff/*
path-exclude /usr/share/info/*
path-exclude /usr/share/linda/*
path-exclude /usr/share/lintian/overrides/*
path-exclude /usr/share/locale/*
path-exclude /usr/share/man/*
EOF
    find "$root/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
    find "$root/usr/share/doc" -mindepth 1 -type d -empty -delete
    rm -rf "$root"/usr/share/{groff,info,linda,lintian/overrides,locale,man}/*
    rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb
    tar -C "$root" -cf "$TARBALL.tmp" .
    mv "$TARBALL.tmp" "$TARBALL"
    echo "base-images: debootstrap took $(($(date +%s) - start)) s"
fi

"$DOCKER" import \
    --change 'CMD ["bash"]' \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --message "debootstrap --variant=minbase $SUITE" \
    "$TARBALL" "$RUNTIME_IMAGE" >/dev/null
echo "base-images: imported $RUNTIME_IMAGE ($("$DOCKER" image inspect -f '{{.Size}}' "$RUNTIME_IMAGE") bytes)"
