# shellcheck shell=bash disable=SC2034
# Shared settings for the podman toolchain scripts; sourced, not executed.
#
# Every path can be overridden from the environment, so CI can keep the whole toolchain
# (storage, configuration, podman-compose venv) in one scratch folder and delete it after.

COTRANSPORT_PODMAN_ROOT=${COTRANSPORT_PODMAN_ROOT:-/var/tmp/cotransport-podman}
# Later runs keep the folders an earlier setup.sh was given, unless told otherwise.
for _var in COTRANSPORT_PODMAN_RUNDIR COTRANSPORT_PODMAN_VENV; do
    if [ -z "${!_var:-}" ] && [ -f "$COTRANSPORT_PODMAN_ROOT/env.sh" ]; then
        printf -v "$_var" '%s' "$(sed -n "s/^export $_var=//p" "$COTRANSPORT_PODMAN_ROOT/env.sh")"
    fi
done
unset _var
# Runtime state (locks, container runtime state) belongs on a tmpfs where one exists, so a
# reboot clears it; podman otherwise mistakes stale state for live containers.
COTRANSPORT_PODMAN_RUNDIR=${COTRANSPORT_PODMAN_RUNDIR:-/run/cotransport-podman}
COTRANSPORT_PODMAN_VENV=${COTRANSPORT_PODMAN_VENV:-$COTRANSPORT_PODMAN_ROOT/venv}

PODMAN_CONF_DIR=$COTRANSPORT_PODMAN_ROOT/conf
PODMAN_GRAPHROOT=$COTRANSPORT_PODMAN_ROOT/storage
PODMAN_ENV_FILE=$COTRANSPORT_PODMAN_ROOT/env.sh

log() { printf '[%s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "error: $*"; exit 1; }

# Wall-clock seconds since the epoch, with fractions, for stage timings.
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

podman_env() {
    export CONTAINERS_CONF=$PODMAN_CONF_DIR/containers.conf
    export CONTAINERS_STORAGE_CONF=$PODMAN_CONF_DIR/storage.conf
    export CONTAINERS_REGISTRIES_CONF=$PODMAN_CONF_DIR/registries.conf
    case ":$PATH:" in
        *":$COTRANSPORT_PODMAN_VENV/bin:"*) ;;
        *) export PATH=$COTRANSPORT_PODMAN_VENV/bin:$PATH ;;
    esac
}
