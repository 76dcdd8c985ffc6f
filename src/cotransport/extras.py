"""Imports that belong to an optional role: a missing package names the extra to install.

The base install holds what a pose worker needs; every heavier package comes with the extra
of the role that uses it (pyproject.toml). A module of such a role imports it as::

    with requires_extra("sim", "simulator"):
        import mujoco

and a service that loads a package only when a run asks for it checks at its start that it
is there (:func:`ensure_installed`), so that a missing extra stops it at once, not mid-run.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from contextlib import contextmanager

from cotransport.errors import MissingExtraError


@contextmanager
def requires_extra(extra: str, role: str) -> Iterator[None]:
    """Turn the failed import of a third-party package into a :class:`MissingExtraError`.

    A missing module of cotransport itself is a broken install, not a missing extra: it is
    raised unchanged.
    """
    try:
        yield
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if not missing or missing.split(".")[0] == "cotransport":
            raise
        raise MissingExtraError(role, extra, missing) from exc


def ensure_installed(extra: str, role: str, *modules: str) -> None:
    """Raise :class:`MissingExtraError` unless every module can be imported (none is)."""
    for module in modules:
        if importlib.util.find_spec(module) is None:
            raise MissingExtraError(role, extra, module)
