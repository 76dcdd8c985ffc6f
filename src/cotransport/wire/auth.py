"""Who speaks in a run: its control frames are signed with keys drawn at setup.

Anyone on the bus can publish on a robot's keys, so a frame's content alone cannot say who
sent it. At setup each robot side (sim or bridge) and each predictor draws a fresh random
key for the run and returns it in its setup reply. A Zenoh reply goes to the query that
asked for it alone, and no key is ever published, so only the planner that set the run up
holds them:

* the robot side signs its ``state`` and ``human`` frames and takes only ``command`` frames
  signed with its key: the planner's;
* the predictor signs its ``horizon`` frames, and names in each the tag of the ``human``
  frame it computed the horizon from: the planner checks it is the robot side's.

A tag is the first 16 bytes of HMAC-SHA256(key, payload), sent as the sample's Zenoh
attachment; a frame's bytes are unchanged (recordings and the JSON schemas stay as they are).
The planner's commands carry two tags end to end, the robot side's and the predictor's:
both keep the run live on them alone, and a ``final`` command ends it on both at once and
frees the robot for the next setup.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

KEY_BYTES = 32
TAG_BYTES = 16
MAX_TAGS = 4


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def sign(key: bytes, payload: bytes) -> bytes:
    return hmac.new(key, payload, hashlib.sha256).digest()[:TAG_BYTES]


def signed_by(key: bytes, payload: bytes, tags: bytes | None) -> bool:
    """Whether ``tags`` (one tag, or a few end to end: a frame for several receivers) hold
    ``key``'s signature of ``payload`` (compared in constant time)."""
    if tags is None or len(tags) % TAG_BYTES or not 0 < len(tags) <= MAX_TAGS * TAG_BYTES:
        return False
    mine = sign(key, payload)
    return any(
        hmac.compare_digest(mine, tags[i : i + TAG_BYTES]) for i in range(0, len(tags), TAG_BYTES)
    )


def attachment_of(sample: object) -> bytes | None:
    """A Zenoh sample's attachment as bytes, or None."""
    attachment = getattr(sample, "attachment", None)
    return attachment.to_bytes() if attachment is not None else None
