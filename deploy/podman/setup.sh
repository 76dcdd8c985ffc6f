#!/usr/bin/env bash
# Prepare a Debian bookworm machine (root, no container registry reachable) to build and run
# the project's images with rootful podman and podman-compose.
#
# Usage: deploy/podman/setup.sh [--venv PATH] [--rebuild] [--no-images]
#
#   --venv PATH   virtual environment for podman-compose (or COTRANSPORT_PODMAN_VENV;
#                 default $COTRANSPORT_PODMAN_ROOT/venv)
#   --rebuild     rebuild the base images even if they exist
#   --no-images   install and configure only
#
# Safe to run again: each stage is skipped when its result is already there. Progress and
# timings go to stderr; stdout carries only `export` lines, so CI can do
#   eval "$(deploy/podman/setup.sh)"
# The same lines are written to $COTRANSPORT_PODMAN_ROOT/env.sh for later steps to source.
set -euo pipefail

rebuild=0
images=1
while [ $# -gt 0 ]; do
    case $1 in
        --venv) COTRANSPORT_PODMAN_VENV=${2:?--venv needs a path}; shift 2 ;;
        --venv=*) COTRANSPORT_PODMAN_VENV=${1#--venv=}; shift ;;
        --rebuild) rebuild=1; shift ;;
        --no-images) images=0; shift ;;
        -h|--help) awk 'NR > 1 && !/^#/ {exit} NR > 1 {sub(/^# ?/, ""); print}' "$0"; exit 0 ;;
        *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
    esac
done

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$here/common.sh"

PODMAN_COMPOSE_VERSION=${PODMAN_COMPOSE_VERSION:-1.6.0}
PYTHON=${PYTHON:-python3}
DEBIAN_SUITE=${DEBIAN_SUITE:-bookworm}
DEBIAN_MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
DEBIAN_SECURITY_MIRROR=${DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}
# Certificates the machine trusts beyond the distribution's (e.g. a TLS-intercepting proxy's);
# update-ca-certificates reads *.crt from here.
LOCAL_CA_DIR=${LOCAL_CA_DIR:-/usr/local/share/ca-certificates}

BASE_IMAGE=localhost/debian-base:$DEBIAN_SUITE
PYTHON_IMAGE=localhost/cotransport-python:3.11-$DEBIAN_SUITE
# The names the project's Dockerfiles use, so they stay the standard ones (the image is
# bookworm, as python:3.11-slim-bookworm is).
PYTHON_IMAGE_ALIASES=(docker.io/library/python:3.11-slim docker.io/library/python:3.11-slim-bookworm)
PYTHON_IMAGE_ALIAS=${PYTHON_IMAGE_ALIASES[0]}

APT_PACKAGES=(podman runc conmon netavark aardvark-dns iptables catatonit debootstrap iproute2 procps openssl
              python3 python3-venv)

[ "$(id -u)" -eq 0 ] || die "run as root (rootful podman)"

declare -a timings=()
stage_start=
stage() { stage_start=$(now); log "== $1"; }
stage_done() {
    local t; t=$(elapsed "$stage_start")
    timings+=("$(printf '%-34s %8ss  %s' "$1" "$t" "${2:-}")")
    log "   $1: ${t}s ${2:-}"
}

# --- 1. Debian packages -------------------------------------------------------------------
stage "apt packages"
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'ok installed' || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
    log "installing: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >&2
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
    stage_done "apt install" "(${#missing[@]} packages)"
else
    stage_done "apt install" "(already installed)"
fi

# --- 2. podman-compose ----------------------------------------------------------------------
stage "podman-compose $PODMAN_COMPOSE_VERSION in $COTRANSPORT_PODMAN_VENV"
have=$("$COTRANSPORT_PODMAN_VENV/bin/python" -c \
    'import importlib.metadata as m; print(m.version("podman-compose"))' 2>/dev/null || true)
if [ "$have" != "$PODMAN_COMPOSE_VERSION" ]; then
    [ -x "$COTRANSPORT_PODMAN_VENV/bin/python" ] || "$PYTHON" -m venv "$COTRANSPORT_PODMAN_VENV"
    "$COTRANSPORT_PODMAN_VENV/bin/python" -m pip install -q "podman-compose==$PODMAN_COMPOSE_VERSION" >&2
    stage_done "podman-compose install"
else
    stage_done "podman-compose install" "(already $have)"
fi

# --- 3. configuration -----------------------------------------------------------------------
stage "configuration in $PODMAN_CONF_DIR"
mkdir -p "$PODMAN_CONF_DIR" "$PODMAN_GRAPHROOT" "$COTRANSPORT_PODMAN_RUNDIR" \
         "$PODMAN_CONF_DIR/networks"

catatonit=$(command -v catatonit || echo /usr/bin/catatonit)

# Workarounds for these machines: crun cannot set podman's default rlimits and refuses hybrid
# cgroups, so runc with explicit ulimits; no systemd as PID 1, so cgroupfs and file events.
# Network definitions live here rather than in /etc/containers/networks, so the project's
# networks never mix with another podman user's on the same machine.
cat > "$PODMAN_CONF_DIR/containers.conf" <<EOF
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
init_path = "$catatonit"

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
tmp_dir = "$COTRANSPORT_PODMAN_RUNDIR/libpod"

[network]
network_backend = "netavark"
network_config_dir = "$PODMAN_CONF_DIR/networks"
EOF

cat > "$PODMAN_CONF_DIR/storage.conf" <<EOF
[storage]
driver = "overlay"
graphroot = "$PODMAN_GRAPHROOT"
runroot = "$COTRANSPORT_PODMAN_RUNDIR/storage"
EOF

# No registry is reachable; short names resolve to docker.io, where the local base images
# are tagged, so `FROM python:3.11-slim` finds them without a pull.
cat > "$PODMAN_CONF_DIR/registries.conf" <<EOF
unqualified-search-registries = ["docker.io"]
short-name-mode = "permissive"
EOF

# netavark turns on IPv4 forwarding; remember the value it had before, for teardown.sh.
[ -f "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig" ] \
    || sysctl -n net.ipv4.ip_forward > "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig"

{
    echo "export CONTAINERS_CONF=$PODMAN_CONF_DIR/containers.conf"
    echo "export CONTAINERS_STORAGE_CONF=$PODMAN_CONF_DIR/storage.conf"
    echo "export CONTAINERS_REGISTRIES_CONF=$PODMAN_CONF_DIR/registries.conf"
    echo "export COTRANSPORT_PODMAN_ROOT=$COTRANSPORT_PODMAN_ROOT"
    echo "export COTRANSPORT_PODMAN_RUNDIR=$COTRANSPORT_PODMAN_RUNDIR"
    echo "export COTRANSPORT_PODMAN_VENV=$COTRANSPORT_PODMAN_VENV"
    echo "export PATH=$COTRANSPORT_PODMAN_VENV/bin:\$PATH"
} > "$PODMAN_ENV_FILE"
podman_env
podman info --format '{{.Host.OCIRuntime.Name}} {{.Host.CgroupManager}} {{.Store.GraphRoot}}' >&2 \
    || die "podman info failed with $CONTAINERS_CONF"
stage_done "configuration"

# --- 4. base image: debootstrap + import ----------------------------------------------------
image_hash() {
    podman image inspect --format '{{index .Config.Labels "org.cotransport.inputs"}}' "$1" 2>/dev/null || true
}

if [ "$images" -eq 1 ]; then
    if [ "$rebuild" -eq 0 ] && podman image exists "$BASE_IMAGE"; then
        timings+=("$(printf '%-34s %8s   %s' "debootstrap + import" "-" "(cached $BASE_IMAGE)")")
        log "== $BASE_IMAGE exists, skipping debootstrap"
    else
        rootfs=$(mktemp -d "$COTRANSPORT_PODMAN_ROOT/rootfs.XXXXXX")
        trap 'rm -rf "$rootfs"' EXIT
        stage "debootstrap --variant=minbase $DEBIAN_SUITE"
        debootstrap --variant=minbase "$DEBIAN_SUITE" "$rootfs" "$DEBIAN_MIRROR" >&2 \
            || { tail -n 30 "$rootfs/debootstrap/debootstrap.log" >&2 || true; die "debootstrap failed"; }
        stage_done "debootstrap" "($(du -sh "$rootfs" | cut -f1))"

        stage "import $BASE_IMAGE"
        cat > "$rootfs/etc/apt/sources.list" <<EOF
deb $DEBIAN_MIRROR $DEBIAN_SUITE main
deb $DEBIAN_MIRROR $DEBIAN_SUITE-updates main
deb $DEBIAN_SECURITY_MIRROR $DEBIAN_SUITE-security main
EOF
        # Keep the image small: nothing here is needed once apt runs `update` again.
        rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin \
               "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/log/*.log \
               "$rootfs"/var/log/apt/* "$rootfs"/debootstrap
        tar --numeric-owner -C "$rootfs" -c . \
            | podman import --change 'CMD ["/bin/bash"]' --change 'ENV LANG=C.UTF-8' \
                  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
                  - "$BASE_IMAGE" >&2
        rm -rf "$rootfs"; trap - EXIT
        stage_done "base image import" "($(podman image inspect --format '{{.Size}}' "$BASE_IMAGE" | numfmt --to=iec) $BASE_IMAGE)"
    fi

    # --- 5. Python image on top -------------------------------------------------------------
    ctx=$(mktemp -d)
    trap 'rm -rf "$ctx"' EXIT
    cp "$here/python-base/Containerfile" "$ctx/Containerfile"
    mkdir -p "$ctx/ca"
    if [ -d "$LOCAL_CA_DIR" ]; then
        (cd "$LOCAL_CA_DIR" && find . -name '*.crt' -exec cp --parents {} "$ctx/ca/" \;)
    fi
    # Rebuild when the base, the Containerfile or the certificates change, not only when missing.
    inputs=$( { podman image inspect --format '{{.Id}}' "$BASE_IMAGE"
                (cd "$ctx" && find . -type f -print0 | sort -z | xargs -0 sha256sum); } \
              | sha256sum | cut -c1-16)
    if [ "$rebuild" -eq 0 ] && podman image exists "$PYTHON_IMAGE" \
            && [ "$(image_hash "$PYTHON_IMAGE")" = "$inputs" ]; then
        timings+=("$(printf '%-34s %8s   %s' "python image build" "-" "(cached $PYTHON_IMAGE)")")
        log "== $PYTHON_IMAGE is up to date, skipping build"
    else
        stage "build $PYTHON_IMAGE ($(find "$ctx/ca" -name '*.crt' | wc -l) local CA certificates)"
        podman build --pull=never --label "org.cotransport.inputs=$inputs" \
            --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$PYTHON_IMAGE" "$ctx" >&2
        stage_done "python image build" "($(podman image inspect --format '{{.Size}}' "$PYTHON_IMAGE" | numfmt --to=iec))"
    fi
    rm -rf "$ctx"; trap - EXIT
    for alias in "${PYTHON_IMAGE_ALIASES[@]}"; do podman tag "$PYTHON_IMAGE" "$alias"; done
    podman run --rm "$PYTHON_IMAGE_ALIAS" python -c \
        'import ssl, sys; print("python", sys.version.split()[0], "at", sys.executable, ssl.OPENSSL_VERSION)' >&2
fi

log "== timings"
for line in "${timings[@]}"; do log "   $line"; done
printf '%s\n' "${timings[@]}" > "$COTRANSPORT_PODMAN_ROOT/timings.txt"
log "storage: $(du -sh "$PODMAN_GRAPHROOT" | cut -f1) in $PODMAN_GRAPHROOT"
log "env: source $PODMAN_ENV_FILE"
cat "$PODMAN_ENV_FILE"
if [ -n "${GITHUB_ENV:-}" ]; then
    sed -n 's/^export \([A-Z_]*\)=\(.*\)$/\1=\2/p' "$PODMAN_ENV_FILE" | grep -v '^PATH=' >> "$GITHUB_ENV"
    echo "$COTRANSPORT_PODMAN_VENV/bin" >> "${GITHUB_PATH:-/dev/null}"
fi
