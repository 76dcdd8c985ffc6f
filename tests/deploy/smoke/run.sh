#!/usr/bin/env bash
# Smoke test of the podman toolchain (deploy/podman): build an image FROM python:3.11-slim,
# run a Zenoh router and a client under podman-compose, check a put/get round trip by service
# name, check that `down` is prompt, and that teardown leaves no containers, pods, networks or
# netavark iptables chains. Run deploy/podman/setup.sh first.
#
# Usage: tests/deploy/smoke/run.sh
#   SMOKE_DOWN_MAX_S=5     fail if `down` takes longer (Python as PID 1 without SIGTERM
#                          handling or `init: true` takes the 10 s kill timeout)
#   SMOKE_CONTROL=1        also time `podman stop` of a container that ignores SIGTERM
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../../.." && pwd)
# shellcheck source-path=SCRIPTDIR source=../../../deploy/podman/common.sh
source "$repo/deploy/podman/common.sh"
[ -f "$PODMAN_CONF_DIR/containers.conf" ] || die "run deploy/podman/setup.sh first"
podman_env
command -v podman-compose >/dev/null || die "podman-compose not in $COTRANSPORT_PODMAN_VENV"

project=cotransport-smoke
down_max_s=${SMOKE_DOWN_MAX_S:-5}
compose=(podman-compose -f "$here/compose.yaml" -p "$project")
label="io.podman.compose.project=$project"
failures=0
declare -a timings=()
fail() { log "FAIL: $*"; failures=$((failures + 1)); }
record() { timings+=("$(printf '%-32s %7ss' "$1" "$2")"); }

cleanup() {
    "${compose[@]}" down -t 1 >/dev/null 2>&1 || true
    "$repo/deploy/podman/teardown.sh" "$project" || true
}
trap cleanup EXIT

links() { ip -o link show | awk -F': ' '{print $2}' | sed 's/@.*//' | sort; }
links_before=$(links)
# aardvark-dns serves the compose network's DNS; zombies wait for this machine's PID 1.
aardvark_live() { { ps -C aardvark-dns -o pid=,stat=,args= || true; } | awk '$2 !~ /^Z/'; }
aardvark_before=$(aardvark_live | wc -l)

log "== system pip install and venv in python:3.11-slim"
podman run --rm python:3.11-slim sh -ec '
    python -m pip install -q --no-cache-dir --root-user-action=ignore six
    python -c "import six"
    python -m venv /tmp/v && /tmp/v/bin/python -m pip --version' >&2 \
    || fail "pip install or venv in python:3.11-slim"

log "== build"
t=$(now)
"${compose[@]}" build >&2 || die "podman-compose build failed"
record "smoke image build" "$(elapsed "$t")"

log "== up"
t=$(now)
"${compose[@]}" up -d >&2 || die "podman-compose up failed"
client=$(podman ps -aq --filter "label=$label" --filter label=com.docker.compose.service=client)
[ -n "$client" ] || die "no client container"
roundtrip=
for _ in $(seq 1 300); do
    if podman logs "$client" 2>/dev/null | grep -q 'ROUNDTRIP OK'; then roundtrip=$(elapsed "$t"); break; fi
    [ "$(podman inspect --format '{{.State.Status}}' "$client")" != exited ] || break
    sleep 0.1
done
if [ -n "$roundtrip" ]; then
    record "up to first round trip" "$roundtrip"
    log "client: $(podman logs "$client" 2>&1 | grep ROUNDTRIP)"
else
    fail "no round trip; client and router logs follow"
    "${compose[@]}" logs >&2 || true
fi
rc=$(podman wait "$client")
[ "$rc" = 0 ] || fail "client exited with $rc"

idle=$(podman ps -q --filter "label=$label" --filter label=com.docker.compose.service=idle)
[ "$(podman inspect --format '{{.HostConfig.Init}}' "$idle")" = true ] \
    || fail "init: true did not reach the idle service"

port=${SMOKE_ROUTER_PORT:-17447}
if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
    log "router's published port 127.0.0.1:$port reachable from the host"
else
    fail "published port 127.0.0.1:$port not reachable"
fi

# Tearing down another project must leave this one, and its firewall rules, alone.
"$repo/deploy/podman/teardown.sh" "$project-unrelated"
[ "$(podman ps -q --filter "label=$label" | wc -l)" -eq 2 ] \
    || fail "teardown of another project stopped this one's containers"
iptables-save | grep -q '^:NETAVARK' || fail "teardown removed chains of a live network"

log "== down"
t=$(now)
"${compose[@]}" down >&2 || fail "podman-compose down failed"
down_s=$(elapsed "$t")
record "down" "$down_s"
awk -v d="$down_s" -v m="$down_max_s" 'BEGIN { exit !(d <= m) }' \
    || fail "down took ${down_s}s (> ${down_max_s}s): a service does not stop on SIGTERM"

if [ "${SMOKE_CONTROL:-0}" = 1 ]; then
    podman run -d --name "$project-control" --label "$label" --entrypoint python \
        localhost/cotransport-smoke:latest -c 'import time; time.sleep(3600)' >/dev/null
    t=$(now)
    podman stop "$project-control" >/dev/null
    record "stop, PID 1 ignoring SIGTERM" "$(elapsed "$t")"
    podman rm "$project-control" >/dev/null
fi

log "== teardown"
trap - EXIT
"$repo/deploy/podman/teardown.sh" "$project"
[ -z "$(podman ps -aq --filter "label=$label")" ] || fail "containers left: $(podman ps -a --filter "label=$label" --format '{{.Names}}')"
[ -z "$(podman pod ls -q --filter "name=^pod_$project\$")" ] || fail "pod pod_$project left"
[ -z "$(podman network ls -q --filter "label=$label")" ] || fail "networks left"
leftover=$({ iptables-save; ip6tables-save; } 2>/dev/null | grep NETAVARK || true)
[ -z "$leftover" ] || fail "iptables leftovers (another podman user's networks?):"$'\n'"$leftover"
if [ -f "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig" ]; then
    [ "$(sysctl -n net.ipv4.ip_forward)" = "$(cat "$COTRANSPORT_PODMAN_ROOT/ip_forward.orig")" ] \
        || fail "net.ipv4.ip_forward not restored"
fi
sleep 0.5
# aardvark-dns (the compose network's DNS) keeps its state in /run/containers/networks
# whatever the configuration; it must exit with the last network that needs it.
if [ "$aardvark_before" -eq 0 ] && [ -n "$(aardvark_live)" ]; then
    fail "aardvark-dns still running: $(aardvark_live)"
fi
new_links=$(comm -13 <(echo "$links_before") <(links))
[ -z "$new_links" ] || fail "network interfaces left: $new_links"

log "== timings"
for line in "${timings[@]}"; do log "   $line"; done
printf '%s\n' "${timings[@]}" > "$COTRANSPORT_PODMAN_ROOT/smoke-timings.txt"
log "storage: $(du -sh "$PODMAN_GRAPHROOT" | cut -f1) in $PODMAN_GRAPHROOT"
if [ "$failures" -gt 0 ]; then
    log "smoke test FAILED ($failures)"
    exit 1
fi
log "smoke test passed"
