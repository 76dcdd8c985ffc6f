#!/usr/bin/env bash
# Fill a wheelhouse in an image's build context with the CPU build of torch for CPython 3.11
# on x86_64 Linux and the wheels it depends on, so that a Dockerfile's
#   pip install --find-links /wheels torch==2.13.0
# takes the CPU wheel instead of the multi-GB CUDA build the public index serves.
#
# Usage: deploy/podman/wheelhouse.sh DEST [REQUIREMENT...]
#
#   DEST          wheelhouse folder, created if missing (e.g. the build context's wheels/)
#   REQUIREMENT   what to fetch (default: torch==2.13.0)
#
# Wheels come from wherever this machine's pip finds them (its pip.conf, PIP_FIND_LINKS,
# PIP_INDEX_URL...); on the build machines that is a local folder of CPU wheels. Elsewhere,
# point it at the CPU index:
#   TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu deploy/podman/wheelhouse.sh DEST
# The torch wheel must be a +cpu build; the script stops before downloading the dependencies
# if it is not. Files already in DEST are kept; running it again fetches nothing new.
set -euo pipefail

[ $# -ge 1 ] || { awk 'NR > 1 && !/^#/ {exit} NR > 1 {sub(/^# ?/, ""); print}' "$0" >&2; exit 2; }
dest=$1; shift
requirements=("$@")
[ ${#requirements[@]} -gt 0 ] || requirements=(torch==2.13.0)

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$here/common.sh"

PYTHON=${PYTHON:-python3}
# The target, not this machine: the image's interpreter and glibc (bookworm: 2.36).
target=(--only-binary=:all: --implementation cp --python-version 3.11
        --abi cp311 --abi abi3 --abi none
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64
        --platform manylinux2014_x86_64)
extra=()
[ -z "${TORCH_INDEX_URL:-}" ] || extra+=(--extra-index-url "$TORCH_INDEX_URL")

mkdir -p "$dest"
dest=$(cd "$dest" && pwd)
scratch=$(mktemp -d "$dest/.download.XXXXXX")
trap 'rm -rf "$scratch"' EXIT

t0=$(now)
# 1. The requirements alone, to check what the machine's pip resolves them to.
"$PYTHON" -m pip download -q --no-deps --find-links "$dest" "${target[@]}" "${extra[@]}" \
    -d "$scratch/top" "${requirements[@]}" >&2
for whl in "$scratch"/top/torch-*.whl; do
    [ -e "$whl" ] || continue
    case $(basename "$whl") in
        *+cpu-*) ;;
        *) die "$(basename "$whl") is not a CPU build; set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu" ;;
    esac
done

# 2. Into the wheelhouse, with their dependencies; pip keeps files DEST already has.
mv -n "$scratch"/top/*.whl "$dest"/ 2>/dev/null || true
"$PYTHON" -m pip download -q --find-links "$dest" "${target[@]}" "${extra[@]}" \
    -d "$dest" "${requirements[@]}" >&2

rm -rf "$scratch"
log "wheelhouse $dest ($(elapsed "$t0")s):"
find "$dest" -maxdepth 1 -name "*.whl" -printf "  %12s  %f\n" | sort -k2 >&2
log "total: $(du -ch "$dest"/*.whl | tail -n 1 | cut -f1)"
