"""Frames: a small JSON header and raw float64 arrays, for the messages that carry arrays.

Layout (``schemas/keys.md``, "Frames")::

    "CTF1" | header length (u32, little-endian) | header (UTF-8 JSON object)
           | zero padding to a multiple of 8 bytes | arrays (float64, little-endian, C order)

The header holds the message's fields, validated against its schema, and ``arrays``: the
``[name, shape]`` of every array in the order they follow. Which arrays a kind carries and
their shapes follow from the header's own fields (:data:`LAYOUTS`); a frame whose arrays
are not exactly those, or whose byte length is not 8 × the elements they hold, is refused.
Decoding copies nothing: the arrays are read-only views of the payload.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from cotransport.checks import FloatArray
from cotransport.wire.kinds import KIND_LAYOUTS, Layout

MAGIC = b"CTF1"
PREFIX = struct.Struct("<4sI")
#: Largest header (bytes): the fields and the array list, never the data.
MAX_HEADER_BYTES = 65_536

#: The arrays of each framed kind, from its header (:data:`~cotransport.wire.kinds.KIND_LAYOUTS`).
LAYOUTS: dict[str, Layout] = {kind: layout for kind, layout in KIND_LAYOUTS.items() if layout}
#: Arrays where +inf is a value (a refused candidate's cost); NaN never is.
PLUS_INF_ALLOWED = frozenset({"costs"})


class Frame(NamedTuple):
    """A decoded frame: its header fields and its arrays by name (read-only views)."""

    header: dict[str, Any]
    arrays: dict[str, FloatArray]

    def json_form(self) -> dict[str, Any]:
        """The frame as one JSON object: its fields and each array as nested lists (what a
        recording's ``json`` channel holds, readable by any JSON tool)."""
        fields = {k: v for k, v in self.header.items() if k != "arrays"}
        return {**fields, **{name: a.tolist() for name, a in self.arrays.items()}}

    def lane(self, lane: int) -> dict[str, Any]:
        """One lane of a per-lane kind (state, human, horizon, command) as a plain message:
        the header's fields and that lane's row of every array, as lists."""
        fields = {k: v for k, v in self.header.items() if k != "arrays"}
        return {**fields, **{name: a[lane].tolist() for name, a in self.arrays.items()}}


def pack(header: dict[str, Any], arrays: Sequence[tuple[str, FloatArray]], dumps: Any) -> bytes:
    """A frame of ``header`` (without ``arrays``) and the named arrays, in this order.

    Args:
        dumps: The JSON encoder of the header (the contract's: no NaN, compact).
    """
    data = [np.ascontiguousarray(a, dtype="<f8") for _, a in arrays]
    layout = [[name, list(a.shape)] for (name, _), a in zip(arrays, data, strict=True)]
    text = dumps({**header, "arrays": layout})
    pad = b"\0" * (-(PREFIX.size + len(text)) % 8)
    return b"".join([PREFIX.pack(MAGIC, len(text)), text, pad, *(a.tobytes() for a in data)])


class FrameError(ValueError):
    """A frame whose layout is wrong; ``field`` says where."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


def split(payload: bytes) -> tuple[bytes, int]:
    """The header bytes of a frame, and the offset where its arrays start.

    Raises:
        FrameError: Not a frame, or a header longer than the payload or the cap.
    """
    if len(payload) < PREFIX.size:
        raise FrameError("$", "shorter than a frame's prefix")
    magic, length = PREFIX.unpack_from(payload)
    if magic != MAGIC:
        raise FrameError("$", f"not a frame (starts with {payload[:4]!r}, expected {MAGIC!r})")
    if length > MAX_HEADER_BYTES or PREFIX.size + length > len(payload):
        raise FrameError("$", f"header of {length} bytes in a payload of {len(payload)}")
    start = PREFIX.size + length
    return payload[PREFIX.size : start], start + (-start % 8)


def arrays_of(kind: str, header: dict[str, Any], payload: bytes, offset: int) -> dict[str, Any]:
    """The arrays of a frame whose header has been validated, checked against the kind's
    layout, byte length and finiteness.

    Raises:
        FrameError: Another list of arrays than the header's fields give, a byte length that
            does not match, or a non-finite value.
    """
    try:
        expected = LAYOUTS[kind](header)
    except (KeyError, IndexError, TypeError, ValueError) as exc:  # fields the schema let through
        raise FrameError("$", f"header does not give the arrays ({exc!r})") from None
    given = [(name, tuple(shape)) for name, shape in header["arrays"]]
    if given != expected:
        raise FrameError("arrays", f"{given} where the header's fields give {expected}")
    sizes = [math.prod(shape) for _, shape in expected]
    if len(payload) - offset != 8 * sum(sizes):
        raise FrameError("$", f"{len(payload) - offset} bytes of arrays, expected {8 * sum(sizes)}")
    data = np.frombuffer(payload, dtype="<f8", count=sum(sizes), offset=offset)
    out, start = {}, 0
    for (name, shape), size in zip(expected, sizes, strict=True):
        out[name] = data[start : start + size].reshape(shape)
        start += size
    rules = [name.rpartition(".")[2] in PLUS_INF_ALLOWED for name, _ in expected]
    if len(set(rules)) == 1 and _admissible(data, rules[0]):
        return out  # one pass over the data where every array has the same rule
    for (name, array), plus_inf in zip(out.items(), rules, strict=True):
        if not _admissible(array, plus_inf):
            raise FrameError(name, "non-finite values")
    return out


def _admissible(array: FloatArray, plus_inf: bool) -> bool:
    """Finite values, or (``plus_inf``) values that are not NaN or -inf."""
    return bool((array > -np.inf).all() if plus_inf else np.isfinite(array).all())


#: Per-lane kinds: every array's first axis is the lanes (the robot keys' frames).
PER_LANE = tuple(
    kind
    for kind, layout in LAYOUTS.items()
    if layout.arrays and all(a.shape[0] == "lanes" for a in layout.arrays)
)
#: Largest header of a per-lane frame a receiver that knows its lanes takes (bytes): every
#: field at its longest, escaped (a halt's 500 characters are 6 KB at most).
MAX_CONTROL_HEADER_BYTES = 8192


def max_frame_bytes(kind: str, lanes: int, horizon: int = 0) -> int:
    """The largest frame of a per-lane kind with ``lanes`` lanes (bytes): the prefix, a
    header of :data:`MAX_CONTROL_HEADER_BYTES`, its padding and the arrays."""
    shapes = LAYOUTS[kind]({"lanes": lanes, "horizon": horizon})
    return PREFIX.size + MAX_CONTROL_HEADER_BYTES + 7 + 8 * sum(math.prod(s) for _, s in shapes)


def json_form_schema(kind: str, header_schema: dict[str, Any]) -> dict[str, Any]:
    """The JSON Schema of :meth:`Frame.json_form` of a per-lane kind, from its header's."""
    properties = {k: v for k, v in header_schema["properties"].items() if k != "arrays"}
    required = [r for r in header_schema["required"] if r != "arrays"]
    for array in LAYOUTS[kind].arrays:
        inner: dict[str, Any] = {"type": "number"}
        sizes = array.shape[1:]
        for size in reversed(sizes):  # a constant, or the horizon's H + 1 poses (at least 2)
            bounds = (
                {"minItems": size, "maxItems": size} if isinstance(size, int) else {"minItems": 2}
            )
            inner = {"type": "array", "items": inner, **bounds}
        name = array.name
        dims = ", ".join(["lanes", *("H + 1" if s == "horizon + 1" else str(s) for s in sizes)])
        properties[name] = {"type": "array", "items": inner, "description": f"({dims}) float64"}
        required.append(name)
    return {**header_schema, "properties": properties, "required": required}
