#!/usr/bin/env bash
# Make a certificate authority and one key + certificate per Zenoh node, for mutual TLS.
#
# Usage: deploy/tls/make-certs.sh [-o DIR] [--days N] [--ca-name NAME] NODE...
#
#   NODE    ROLE[@NAME][:SAN,SAN...]  e.g.  router:router,zenoh.lan,10.42.0.1
#                                            pose-worker@worker-b
#           ROLE is the certificate's common name, which the router's access control
#           matches (router, planner, sim, predictor, recorder, fetch-bridge, pose-worker);
#           NAME names the files (default ROLE), so several hosts can hold the same role
#           with keys of their own; SANs (DNS names or IP addresses) are needed on the
#           router's certificate: clients check that the name they connect to is among them.
#   -o DIR  output folder (default deploy/tls/certs; git ignores it)
#   --days  validity of the node certificates (default 365; the CA gets 10 years)
#
# Writes DIR/ca.pem + DIR/ca.key (the CA; keep ca.key off the machines that run nodes) and
# DIR/NAME.pem + DIR/NAME.key per node. An existing CA in DIR is reused, so nodes can be
# added later; existing node files are kept unless --force. Private keys are mode 0600.
set -euo pipefail

out=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/certs
days=365
ca_name="cotransport CA"
force=0
nodes=()
while [ $# -gt 0 ]; do
    case $1 in
        -o) out=${2:?-o needs a folder}; shift 2 ;;
        --days) days=${2:?--days needs a number}; shift 2 ;;
        --ca-name) ca_name=${2:?--ca-name needs a name}; shift 2 ;;
        --force) force=1; shift ;;
        -h|--help) awk 'NR > 1 && !/^#/ {exit} NR > 1 {sub(/^# ?/, ""); print}' "$0"; exit 0 ;;
        -*) echo "unknown option: $1 (see --help)" >&2; exit 2 ;;
        *) nodes+=("$1"); shift ;;
    esac
done
[ ${#nodes[@]} -gt 0 ] || { echo "no NODE given (see --help)" >&2; exit 2; }
command -v openssl >/dev/null || { echo "openssl not found" >&2; exit 1; }

mkdir -p "$out"
umask 077
if [ ! -f "$out/ca.pem" ] || [ ! -f "$out/ca.key" ]; then
    openssl req -x509 -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 \
        -keyout "$out/ca.key" -out "$out/ca.pem" -days 3650 -subj "/CN=$ca_name" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
    chmod 0644 "$out/ca.pem"
    echo "CA: $out/ca.pem"
fi

for node in "${nodes[@]}"; do
    spec=${node%%:*}
    sans=
    [ "$spec" = "$node" ] || sans=${node#*:}
    role=${spec%%@*}
    name=$role
    [ "$spec" = "$role" ] || name=${spec#*@}
    case $role$name in
        *[!A-Za-z0-9._-]*|"") echo "bad node name: $node" >&2; exit 2 ;;
    esac
    if [ -f "$out/$name.pem" ] && [ "$force" -eq 0 ]; then
        echo "$name: kept $out/$name.pem (--force makes a new one)"
        continue
    fi
    san_list=
    IFS=, read -r -a san_items <<<"$sans"
    for san in "${san_items[@]}"; do
        [ -n "$san" ] || continue
        if [[ $san =~ ^[0-9.]+$ || $san == *:* ]]; then kind=IP; else kind=DNS; fi
        san_list+="${san_list:+,}$kind:$san"
    done
    ext=$(mktemp)
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        # Every node is a TLS client of the router; the router is also a server.
        echo "extendedKeyUsage=serverAuth,clientAuth"
        [ -z "$san_list" ] || echo "subjectAltName=$san_list"
    } > "$ext"
    openssl req -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 \
        -keyout "$out/$name.key" -out "$out/$name.csr" -subj "/CN=$role" 2>/dev/null
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -out "$out/$name.pem" -days "$days" -extfile "$ext" 2>/dev/null
    rm -f "$ext" "$out/$name.csr"
    chmod 0644 "$out/$name.pem"
    echo "$name: $out/$name.pem (CN=$role${san_list:+, $san_list})"
done
