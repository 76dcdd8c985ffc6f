"""Split pyproject.toml's pinned dependencies into the image builds' requirement files.

Writes ``build.txt`` (the build backend), ``base.txt`` (the base install: a pose worker's)
and one file per extra but ``dev``, ``test`` and ``all`` (``sim.txt``, ``predictor.txt``, ...), each
with the extras it names expanded, into the given folder. Each image installs the files of
its role only, while the pins stay in one place: pyproject.toml.

Usage: python requirements.py PYPROJECT OUT_DIR
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

SELF = re.compile(r"^cotransport\[([\w,\s-]+)\]$")
NOT_FOR_IMAGES = {"dev", "test", "all"}


def expanded(extras: dict[str, list[str]], name: str) -> list[str]:
    """An extra's requirements, with ``cotransport[a,b]`` replaced by a's and b's."""
    out: list[str] = []
    for requirement in extras[name]:
        match = SELF.match(requirement.replace(" ", ""))
        inner = match.group(1).split(",") if match else []
        for line in [r for e in inner for r in expanded(extras, e)] or [requirement]:
            if line not in out:
                out.append(line)
    return out


def main(pyproject: str, out_dir: str) -> int:
    project = tomllib.loads(Path(pyproject).read_text())["project"]
    extras = project["optional-dependencies"]
    files = {"build.txt": tomllib.loads(Path(pyproject).read_text())["build-system"]["requires"]}
    files["base.txt"] = project["dependencies"]
    files |= {f"{n}.txt": expanded(extras, n) for n in extras if n not in NOT_FOR_IMAGES}
    unpinned = [r for lines in files.values() for r in lines if "==" not in r]
    if unpinned:
        print(f"unpinned dependencies in {pyproject}: {unpinned}", file=sys.stderr)
        return 1
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, lines in files.items():
        (out / name).write_text("".join(f"{line}\n" for line in lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
