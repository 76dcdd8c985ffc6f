"""Roles behind extras: a missing package names the extra that installs it."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

from cotransport.errors import CotransportError, MissingExtraError
from cotransport.extras import ensure_installed, requires_extra

ROOT = Path(__file__).resolve().parents[1]
EXTRAS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]


def test_a_missing_package_names_its_extra() -> None:
    with pytest.raises(MissingExtraError) as caught, requires_extra("sim", "simulator"):
        import no_such_package_of_cotransport  # type: ignore[import-not-found]  # noqa: F401
    error = caught.value
    assert (error.role, error.extra, error.module) == (
        "simulator",
        "sim",
        "no_such_package_of_cotransport",
    )
    assert str(error) == (
        "cotransport's simulator needs the [sim] extra (no_such_package_of_cotransport is not "
        "installed): pip install 'cotransport[sim]'"
    )
    assert isinstance(error, ImportError)
    assert isinstance(error, CotransportError)
    assert isinstance(error.__cause__, ModuleNotFoundError)


def test_a_missing_module_of_cotransport_is_not_an_extra() -> None:
    with pytest.raises(ModuleNotFoundError) as caught, requires_extra("sim", "simulator"):
        import cotransport.no_such_module  # type: ignore[import-not-found]  # noqa: F401
    assert not isinstance(caught.value, MissingExtraError)
    assert caught.value.name == "cotransport.no_such_module"


def test_ensure_installed_checks_without_importing() -> None:
    ensure_installed("plots", "figures", "json", "numpy")  # present: nothing raised
    with pytest.raises(MissingExtraError, match=r"\[recorder\] extra \(no_such_mcap"):
        ensure_installed("recorder", "recorder", "json", "no_such_mcap")


def extras_named_in_the_source() -> set[str]:
    """Every extra a ``requires_extra`` or ``ensure_installed`` call names."""
    named = set()
    for path in [*(ROOT / "src").rglob("*.py"), *(ROOT / "services").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id in {"requires_extra", "ensure_installed"}
            ):
                first = node.args[0]
                assert isinstance(first, ast.Constant), f"{path}: the extra is a literal"
                named.add(str(first.value))
    return named


def test_every_extra_the_code_names_exists() -> None:
    named = extras_named_in_the_source()
    roles = {"sim", "predictor", "api", "plots", "recorder", "bench", "planner", "test", "viz"}
    assert roles <= named
    assert named <= set(EXTRAS), named - set(EXTRAS)


def test_all_holds_every_role() -> None:
    roles = set(EXTRAS) - {"all", "dev", "test", "planner"}
    (line,) = EXTRAS["all"]
    assert line.startswith("cotransport[")
    assert set(line.removeprefix("cotransport[").removesuffix("]").split(",")) == roles
