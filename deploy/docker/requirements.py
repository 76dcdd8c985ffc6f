"""Split pyproject.toml's pinned dependencies into the image builds' requirement files.

Writes ``build.txt`` (the build backend), ``core.txt`` (every runtime dependency but torch)
and ``torch.txt`` (torch alone) into the given folder, so that only the images that run the
LSTM carry torch, while the pins stay in one place: pyproject.toml.

Usage: python requirements.py PYPROJECT OUT_DIR
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

HEAVY = {"torch"}


def name_of(requirement: str) -> str:
    return re.split(r"[\s\[<>=!~;@]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def main(pyproject: str, out_dir: str) -> int:
    project = tomllib.loads(Path(pyproject).read_text())
    unpinned = [r for r in project["project"]["dependencies"] if "==" not in r]
    if unpinned:
        print(f"unpinned dependencies in {pyproject}: {unpinned}", file=sys.stderr)
        return 1
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runtime = project["project"]["dependencies"]
    files = {
        "build.txt": project["build-system"]["requires"],
        "core.txt": [r for r in runtime if name_of(r) not in HEAVY],
        "torch.txt": [r for r in runtime if name_of(r) in HEAVY],
    }
    for name, lines in files.items():
        (out / name).write_text("".join(f"{line}\n" for line in lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
