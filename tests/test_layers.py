"""The library's layers import only downwards: numerics < wire < runtime < apps < services."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cotransport"
#: Each layer and what it must not import (anything above it, and I/O for the numerics).
FORBIDDEN = {
    "numerics": ("cotransport.wire", "cotransport.runtime", "cotransport.apps", "zenoh"),
    "wire": ("cotransport.runtime", "cotransport.apps", "zenoh"),
    "runtime": ("cotransport.apps",),
    "apps": (),
}
ABOVE_ALL = ("cotransport.services",)


def imported_modules(path: Path) -> list[str]:
    """Absolute module names a file imports (relative imports resolved)."""
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            names += [base] + [f"{base}.{alias.name}" for alias in node.names]
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_nothing_above_it(layer: str) -> None:
    files = sorted((PACKAGE / layer).rglob("*.py"))
    assert files, layer
    offences = [
        f"{path.relative_to(PACKAGE)} imports {name}"
        for path in files
        for name in imported_modules(path)
        if name.startswith((*FORBIDDEN[layer], *ABOVE_ALL))
    ]
    assert not offences, "\n".join(offences)


def test_the_shared_base_imports_no_layer() -> None:
    for path in sorted(PACKAGE.glob("*.py")):
        layers = tuple(f"cotransport.{layer}" for layer in FORBIDDEN) + ABOVE_ALL
        bad = [n for n in imported_modules(path) if n.startswith(layers)]
        assert path.name == "spec.py" or not bad, (path.name, bad)
