"""Who may release an e-stop: operators, each with a key the robot side knows.

Anyone may stop the robot: an engagement is never refused. A release is another matter:
it lets the robot move again, so it follows the authority that engaged. An operator signs
an e-stop message as a run's participants sign their frames (``auth.sign``: an HMAC tag as
the sample's attachment) with the key given to them, and names themselves in it
(``authority``). The bridge holds every operator's key in a file
(``{"alice": "<64 hex digits>", ...}``, ``--estop-keys``); an e-stop engaged by alice is
released by alice alone, and with operators configured no unsigned release is taken.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from cotransport.errors import ParameterError

from . import auth
from .messages import now_us

#: An operator's name, as in the ``authority`` field of ``schemas/estop.json``.
OPERATOR_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")

ENV_KEYS = "COTRANSPORT_ESTOP_KEYS"


def load_keys(path: Path) -> dict[str, bytes]:
    """Read an operator key file.

    Raises:
        ParameterError: unreadable, not a JSON object of names to 32-byte hex keys.
    """
    try:
        table = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError("estop_keys", "a readable JSON file", f"{path}: {exc}") from None
    if not isinstance(table, dict) or not table:
        raise ParameterError("estop_keys", "a JSON object of operator names to keys", path)
    keys: dict[str, bytes] = {}
    for name, text in table.items():
        if not OPERATOR_NAME.fullmatch(name):
            raise ParameterError("estop_keys", f"names matching {OPERATOR_NAME.pattern}", name)
        try:
            key = bytes.fromhex(text) if isinstance(text, str) else b""
        except ValueError:
            key = b""
        if len(key) != auth.KEY_BYTES:
            raise ParameterError(
                "estop_keys", f"{2 * auth.KEY_BYTES} hex digits per operator", f"{name}: ..."
            )
        keys[name] = key
    return keys


def keys_from(path: Path | None) -> dict[str, bytes]:
    """The operator keys of ``path``, else of ``$COTRANSPORT_ESTOP_KEYS``; none if neither."""
    chosen = path or (Path(os.environ[ENV_KEYS]) if os.environ.get(ENV_KEYS) else None)
    return load_keys(chosen) if chosen else {}


def authority_of(name: object, payload: bytes, tags: bytes | None, keys: dict[str, bytes]) -> str:
    """The operator who verifiably sent ``payload`` (the message names them in ``authority``
    and its tag is their key's), or "" when nobody can be told: no name, an unknown one or a
    bad signature."""
    if not isinstance(name, str) or name not in keys:
        return ""
    return name if auth.signed_by(keys[name], payload, tags) else ""


def estop_message(
    robot: str, engaged: bool, reason: str, authority: str | None
) -> dict[str, object]:
    """An ``estop`` message stamped now."""
    message: dict[str, object] = {
        "robot": robot,
        "engaged": engaged,
        "stamp_us": now_us(),
        "reason": reason,
    }
    if authority:
        message["authority"] = authority
    return message
