#!/usr/bin/env bash
# Build the images locally: a base image, the Python wheels, then the two images of docker/Dockerfile.
#
#   docker/build.sh                          # ibvs-companion:local (slim) and ibvs-sitl:local (full)
#   docker/build.sh --platform linux/arm64   # ibvs-companion:arm64, the slim image for arm64 computers
#   docker/build.sh --cluster                # also ibvs-cluster:local (the SITL image with Ray)
#   BASE_IMAGE=python:3.11-slim docker/build.sh   # with a registry: a public base, wheels still prefetched
#
# No registry: the base is debootstrapped from Debian (for arm64 through qemu-user-static and binfmt,
# which must be registered with the F flag, as Debian's qemu-user-static package does). The legacy
# builder (no buildx) runs the arm64 stages through binfmt but labels what it builds with the host's
# architecture and then refuses its own stages under --platform: the build runs without it, and
# docker/set-architecture.py labels the finished image arm64. The wheels
# are fetched by the host's pip (which knows this machine's index and CA bundle; a container does
# not) into docker/wheels/, for the build's --no-index install; for arm64, pip's --platform
# download of the companion's wheels. Each step says what it does and how long it took; the whole
# docker log goes to docker/wheels/build.log.
#
# Environment: BASE_IMAGE (default: the local base, built if missing), COMPANION_IMAGE and
# SITL_IMAGE (the tags), DEBIAN_MIRROR and DEBIAN_SUITE for the local base (default:
# deb.debian.org, bookworm).
set -euo pipefail
cd "$(dirname "$0")/.."
platform=""
cluster=""
if [ "${1:-}" = "--platform" ]; then platform="${2:?--platform needs linux/amd64 or linux/arm64}"; fi
if [ "${1:-}" = "--cluster" ]; then cluster=1; fi
arch="$(dpkg --print-architecture 2>/dev/null || echo amd64)"
case "$platform" in
    "" | "linux/$arch") platform="" ;;
    linux/arm64) arch=arm64 ;;
    *) echo "build.sh: --platform $platform: linux/amd64 or linux/arm64" >&2; exit 2 ;;
esac
if [ -n "$platform" ] && ! grep -qs '^flags: .*F' /proc/sys/fs/binfmt_misc/qemu-aarch64; then
    echo "build.sh: --platform $platform needs qemu-aarch64 registered with binfmt_misc and the F flag" \
         "(apt-get install qemu-user-static binfmt-support, as root); /proc/sys/fs/binfmt_misc/qemu-aarch64 has none" >&2
    exit 1
fi
SUITE="${DEBIAN_SUITE:-bookworm}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
LOCAL_BASE="ibvs-base:$SUITE-$arch"
if [ -n "$platform" ]; then
    COMPANION_IMAGE="${COMPANION_IMAGE:-ibvs-companion:$arch}"
else
    COMPANION_IMAGE="${COMPANION_IMAGE:-ibvs-companion:local}"
    SITL_IMAGE="${SITL_IMAGE:-ibvs-sitl:local}"
    CLUSTER_IMAGE="${CLUSTER_IMAGE:-ibvs-cluster:local}"
fi
started=$(date +%s)
step_started=$started
step_name=""

step() {  # step "what": ends the step before (with its time) and says what comes next
    local now
    now=$(date +%s)
    if [ -n "$step_name" ]; then echo "build.sh: $step_name: done in $((now - step_started)) s" >&2; fi
    step_name="$1"
    step_started=$now
    if [ -n "$1" ]; then echo "build.sh: $1 ..." >&2; fi
}

docker_build() {  # docker_build TARGET TAG: the Dockerfile's steps as they start, the log kept
    local log=docker/wheels/build.log pattern='^(Step [0-9]+/[0-9]+ :|#[0-9]+ \[)' seen=0 pid i
    local -a lines
    docker build --force-rm -f docker/Dockerfile --target "$1" \
        --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$2" . >>"$log" 2>&1 </dev/null &
    pid=$!
    while :; do  # one line per Dockerfile step as it starts (the legacy builder's or BuildKit's)
        mapfile -t lines < <(grep -E "$pattern" "$log" || true)
        for ((i = seen; i < ${#lines[@]}; i++)); do
            echo "build.sh:   [$(( $(date +%s) - step_started )) s] ${lines[i]:0:100}" >&2
        done
        seen=${#lines[@]}
        kill -0 "$pid" 2>/dev/null || break
        sleep 2
    done
    if ! wait "$pid"; then
        echo "build.sh: docker build --target $1 failed; the end of $log:" >&2
        tail -n 30 "$log" >&2
        return 1
    fi
}

if [ -z "${BASE_IMAGE:-}" ]; then
    BASE_IMAGE="$LOCAL_BASE"
    if ! docker image inspect "$LOCAL_BASE" >/dev/null 2>&1; then
        step "debootstrap $SUITE $arch from $MIRROR (the local base image; a few minutes, more under emulation)"
        command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap >/dev/null; }
        root="$(mktemp -d)"
        trap 'rm -rf "$root"' EXIT
        debootstrap --arch="$arch" --variant=minbase --include=python3,python3-venv,ca-certificates \
            "$SUITE" "$root" "$MIRROR" >/dev/null
        rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
        tar -C "$root" -c . | docker import --change 'CMD ["/bin/bash"]' - "$LOCAL_BASE" >/dev/null
        rm -rf "$root"
        trap - EXIT
    fi
fi

step "wheels into docker/wheels (host pip)"
rm -rf docker/wheels && mkdir -p docker/wheels/deps docker/wheels/project docker/wheels/cluster
if [ -n "$platform" ]; then  # the companion's wheels for that platform (every one has a manylinux wheel)
    python3 -m pip wheel -q --no-deps --wheel-dir docker/wheels/project . >/dev/null
    grep -vE '^\s*(#|$)' docker/companion-requirements.txt | xargs python3 -m pip download -q --no-deps \
        --only-binary=:all: --python-version 3.11 --implementation cp --platform manylinux2014_aarch64 \
        --platform manylinux_2_17_aarch64 --platform manylinux_2_28_aarch64 --dest docker/wheels/deps >/dev/null
else
    python3 -m pip wheel -q --wheel-dir docker/wheels/deps . >/dev/null
    mv docker/wheels/deps/ibvs_companion-*.whl docker/wheels/project/  # its own layer: the deps' layer stays cached
    if [ -n "$cluster" ]; then python3 -m pip download -q --dest docker/wheels/cluster "ray[client]>=2.9" "pyarrow>=14" >/dev/null; fi
fi

size() { docker image inspect -f '{{.Size}}' "$1" | awk '{printf "%.0f MB", $1/1e6}'; }
step "image $COMPANION_IMAGE (--target companion${platform:+, $platform}) from $BASE_IMAGE"
docker_build companion "$COMPANION_IMAGE"
if [ -n "$platform" ]; then python3 docker/set-architecture.py "$COMPANION_IMAGE" "$arch"; fi
echo "build.sh: $COMPANION_IMAGE: $(size "$COMPANION_IMAGE")" >&2
if [ -z "$platform" ]; then
    step "image $SITL_IMAGE (--target sitl) from $BASE_IMAGE"
    docker_build sitl "$SITL_IMAGE"
    echo "build.sh: $SITL_IMAGE: $(size "$SITL_IMAGE")" >&2
fi
if [ -n "$cluster" ]; then
    step "image $CLUSTER_IMAGE (--target cluster) from $SITL_IMAGE's stages"
    docker_build cluster "$CLUSTER_IMAGE"
    echo "build.sh: $CLUSTER_IMAGE: $(size "$CLUSTER_IMAGE")" >&2
fi
step ""
echo "build.sh: built in $(( $(date +%s) - started )) s" >&2
