#!/usr/bin/env bash
# Remove what the project's compose runs left behind in the podman set up by setup.sh.
#
# Usage: deploy/podman/teardown.sh [--volumes] [--purge] [PROJECT...]
#
#   PROJECT    compose project names (default: every project with containers or networks in
#              this podman storage)
#   --volumes  also the projects' named volumes (their data: results, recordings)
#   --purge    also delete all images and the storage folder ($COTRANSPORT_PODMAN_ROOT/storage)
#
# For each project: its containers, pods and networks (and volumes with --volumes). Then the iptables chains netavark
# leaves after its last network is gone (NETAVARK_FORWARD, NETAVARK-HOSTPORT-*, with the
# jumps into them), but only when no netavark network of anyone is still live; and
# net.ipv4.ip_forward goes back to the value setup.sh recorded. Other chains and rules are
# never touched.
set -euo pipefail

purge=0
volumes=0
projects=()
for arg in "$@"; do
    case $arg in
        --purge) purge=1 ;;
        --volumes) volumes=1 ;;
        -h|--help) awk 'NR > 1 && !/^#/ {exit} NR > 1 {sub(/^# ?/, ""); print}' "$0"; exit 0 ;;
        -*) echo "unknown option: $arg (see --help)" >&2; exit 2 ;;
        *) projects+=("$arg") ;;
    esac
done

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$here/common.sh"
[ -f "$PODMAN_CONF_DIR/containers.conf" ] || die "no configuration in $PODMAN_CONF_DIR (run setup.sh)"
podman_env

LABEL=io.podman.compose.project

if [ ${#projects[@]} -eq 0 ]; then
    mapfile -t projects < <(
        { podman ps -a --format "{{index .Labels \"$LABEL\"}}"
          podman network ls -q --filter "label=$LABEL" \
              | xargs -r podman network inspect --format "{{index .Labels \"$LABEL\"}}"; } \
        | grep -v '^$' | sort -u || true)
fi

for project in "${projects[@]}"; do
    log "project $project"
    mapfile -t ids < <(podman ps -aq --filter "label=$LABEL=$project")
    if [ ${#ids[@]} -gt 0 ]; then
        log "  removing ${#ids[@]} containers"
        # depends_on becomes podman's --requires: a container goes only with its dependents.
        podman rm -f --depend --ignore -t 2 "${ids[@]}" >/dev/null
    fi
    mapfile -t pods < <(podman pod ls -q --filter "name=^pod_${project}\$")
    if [ ${#pods[@]} -gt 0 ]; then
        log "  removing pod pod_$project"
        podman pod rm -f "${pods[@]}" >/dev/null
    fi
    if [ "$volumes" -eq 1 ]; then
        mapfile -t vols < <(podman volume ls -q --filter "label=$LABEL=$project")
        if [ ${#vols[@]} -gt 0 ]; then
            log "  removing volumes: ${vols[*]}"
            podman volume rm -f "${vols[@]}" >/dev/null
        fi
    fi
    mapfile -t nets < <(podman network ls -q --filter "label=$LABEL=$project")
    if [ ${#nets[@]} -gt 0 ]; then
        log "  removing networks: ${nets[*]}"
        podman network rm -f "${nets[@]}" >/dev/null
    fi
done

if [ "$purge" -eq 1 ]; then
    log "purging all containers, pods, images and $PODMAN_GRAPHROOT"
    podman rm -af -t 2 >/dev/null || true
    podman pod rm -af >/dev/null || true
    podman network prune -f >/dev/null || true
    podman system reset -f >/dev/null 2>&1 || true
    rm -rf "$PODMAN_GRAPHROOT" "$COTRANSPORT_PODMAN_RUNDIR"
fi

# --- firewall leftovers ----------------------------------------------------------------------
# netavark keeps the chains it hangs networks on (NETAVARK_FORWARD, NETAVARK-HOSTPORT-*) after
# the last network is gone, and netavark 1.4 also leaves an empty NETAVARK-DN-<id> per network
# that published ports. A rule in any of its chains other than the two static hostport ones
# means a network is still live (another podman user's, perhaps): leave everything then.
cleanup_chains() {
    local ipt=$1 save=$2 dump tdump table chain chains
    command -v "$ipt" >/dev/null || return 0
    dump=$("$save" 2>/dev/null) || return 0
    if grep -E '^-A NETAVARK' <<<"$dump" \
            | grep -qvE '^-A NETAVARK-HOSTPORT-(MASQ|SETMARK) '; then
        log "$ipt: netavark networks still live, leaving its chains"
        return 0
    fi
    for table in filter nat; do
        tdump=$(awk -v t="*$table" '$0 == t {in_t = 1; next} /^COMMIT/ {in_t = 0} in_t' <<<"$dump")
        # Jumps from the built-in chains into netavark's; xargs keeps the quoted comments whole.
        { grep -E '^-A (PREROUTING|INPUT|FORWARD|OUTPUT|POSTROUTING) .*-j NETAVARK' <<<"$tdump" || true; } \
            | while read -r rule; do xargs "$ipt" -t "$table" <<<"${rule/#-A/-D}"; done
        mapfile -t chains < <(sed -n 's/^:\(NETAVARK[^ ]*\) .*/\1/p' <<<"$tdump")
        # Flush all before deleting any: one may still jump to another.
        for chain in "${chains[@]}"; do "$ipt" -t "$table" -F "$chain"; done
        for chain in "${chains[@]}"; do
            "$ipt" -t "$table" -X "$chain"
            log "$ipt: removed $table/$chain"
        done
    done
}
cleanup_chains iptables iptables-save
cleanup_chains ip6tables ip6tables-save

if ! { iptables-save 2>/dev/null; ip6tables-save 2>/dev/null; } | grep -q '^:NETAVARK' \
        && [ -f "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig" ]; then
    orig=$(cat "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig")
    if [ "$(sysctl -n net.ipv4.ip_forward)" != "$orig" ]; then
        sysctl -qw "net.ipv4.ip_forward=$orig"
        log "net.ipv4.ip_forward restored to $orig"
    fi
fi
