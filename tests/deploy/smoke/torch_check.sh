#!/usr/bin/env bash
# Check that an image build takes torch's CPU wheel from a wheelhouse filled by
# deploy/podman/wheelhouse.sh (torch.Dockerfile). Run deploy/podman/setup.sh first.
# The build context is a scratch folder, so the ~200 MB of wheels never land in the repo.
#
# Usage: tests/deploy/smoke/torch_check.sh   (KEEP_IMAGE=1 keeps the 1.1 GB image)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../../.." && pwd)
# shellcheck source-path=SCRIPTDIR source=../../../deploy/podman/common.sh
source "$repo/deploy/podman/common.sh"
[ -f "$PODMAN_CONF_DIR/containers.conf" ] || die "run deploy/podman/setup.sh first"
podman_env

image=localhost/cotransport-torch-check:latest
ctx=$(mktemp -d "$COTRANSPORT_PODMAN_ROOT/torch-ctx.XXXXXX")
trap 'rm -rf "$ctx"' EXIT

t=$(now)
"$repo/deploy/podman/wheelhouse.sh" "$ctx/wheels" torch==2.13.0
log "wheelhouse: $(elapsed "$t")s"

t=$(now)
podman build -f "$here/torch.Dockerfile" -t "$image" "$ctx" >&2
log "torch image build: $(elapsed "$t")s, $(podman image inspect --format '{{.Size}}' "$image" | numfmt --to=iec)"

version=$(podman run --rm "$image" python -W ignore -c 'import torch; print(torch.__version__)')
[ "${KEEP_IMAGE:-0}" = 1 ] || podman rmi "$image" >/dev/null
case $version in
    *+cpu) log "torch $version in the image: CPU build from the wheelhouse" ;;
    *) die "torch $version in the image is not the CPU build" ;;
esac
