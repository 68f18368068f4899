#!/usr/bin/env bash
# Build the images locally: a base image, the Python wheels, then the ibvs-companion image.
#
#   docker/build.sh                      # no registry: debootstrap a Debian base, wheels from the host
#   BASE_IMAGE=python:3.11-slim docker/build.sh   # with a registry: a public base, wheels still prefetched
#
# Environment: BASE_IMAGE (default: the local base, built if missing), IMAGE (default
# ibvs-companion:local), DEBIAN_MIRROR and DEBIAN_SUITE for the local base (default: the host's
# Debian mirror, bookworm). The wheels are fetched by the host's pip (which knows this machine's
# index and CA bundle; a container does not) into docker/wheels/, for the build's --no-index install.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE="${IMAGE:-ibvs-companion:local}"
LOCAL_BASE="ibvs-base:bookworm"
SUITE="${DEBIAN_SUITE:-bookworm}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
started=$(date +%s)

if [ -z "${BASE_IMAGE:-}" ]; then
    BASE_IMAGE="$LOCAL_BASE"
    if ! docker image inspect "$LOCAL_BASE" >/dev/null 2>&1; then
        command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap >/dev/null; }
        root="$(mktemp -d)"
        trap 'rm -rf "$root"' EXIT
        echo "build.sh: debootstrap $SUITE from $MIRROR (the local base image)" >&2
        debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates "$SUITE" "$root" "$MIRROR" >/dev/null
        rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
        tar -C "$root" -c . | docker import --change 'CMD ["/bin/bash"]' - "$LOCAL_BASE" >/dev/null
        rm -rf "$root"
        trap - EXIT
    fi
fi

echo "build.sh: wheels into docker/wheels (host pip)" >&2
rm -rf docker/wheels && mkdir -p docker/wheels/deps docker/wheels/project
python3 -m pip wheel -q --wheel-dir docker/wheels/deps . >/dev/null
mv docker/wheels/deps/ibvs_companion-*.whl docker/wheels/project/  # its own layer: the deps' layer stays cached

echo "build.sh: image $IMAGE from $BASE_IMAGE" >&2
docker build -q -f docker/Dockerfile --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$IMAGE" . >/dev/null
echo "build.sh: $IMAGE built in $(( $(date +%s) - started )) s ($(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}'))" >&2
