"""The wire contract: JSON messages validated against ``schemas/`` at every boundary.

A message is UTF-8 JSON. Standard JSON has no NaN or infinity, and this module refuses the
tokens Python's json would accept for them, as well as numbers that overflow to infinity,
so a non-finite value never gets past a decoder. Bulk numeric arrays travel as
``{"shape": [...], "base64": "<little-endian float64>"}`` (``float64_array`` in
``schemas/common.json``).

:class:`Contract` loads the schemas (references into ``common.json`` are inlined) and
compiles them once; :meth:`Contract.decode` checks size, JSON, finiteness and schema, and
raises :class:`BadMessage` naming the offending field.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from importlib.resources import files
from pathlib import Path
from typing import Any, Protocol

import fastjsonschema
import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError
from cotransport.numerics.trajectories import MAX_PATH_POINTS
from cotransport.wire import frames
from cotransport.wire.frames import Frame
from cotransport.wire.kinds import KIND_LAYOUTS

#: Largest payload accepted on any key (bytes); bulk candidate batches are the big ones.
MAX_PAYLOAD_BYTES = 4_000_000
#: Largest payload of the kinds that are small whatever they hold (bytes): every field at
#: its longest, each character escaped (``\\ud83d\\ude00``), fits in it. A receiver checks
#: the size before it copies or reads a byte (:meth:`Contract.take`).
MAX_BYTES_OF = {"estop": 8192, "handle_pose": 8192}
#: Most strings, arrays and objects a message larger than :data:`SMALL_JSON_BYTES` may hold:
#: ``json.loads`` builds them in C without letting another thread run (4 MB of ``[],`` hold
#: the interpreter for 0.7 s), while numbers go through this module's hooks, which do. The
#: largest legal message, a setup with a path and a human recording, has 2 rows of each
#: per pose, and a few dozen more.
MAX_JSON_NODES = 2 * MAX_PATH_POINTS + 1024
#: Below this size a message is read whatever it holds (at most ~10 ms of C).
SMALL_JSON_BYTES = 65_536

#: Every message kind (one schema each): :data:`~cotransport.wire.kinds.KIND_LAYOUTS`'s.
KINDS = tuple(KIND_LAYOUTS)


def schema_dir() -> Path:
    """Where the schemas are (the repository's ``schemas/``, installed as a package)."""
    return Path(str(files("cotransport") / "schemas"))


class BadMessage(CotransportError):  # noqa: N818 (a message, not an error of ours)
    """A message that breaks the contract; ``field`` is where (``"theta"``, ``"$"``)."""

    def __init__(self, kind: str, field: str, reason: str) -> None:
        self.kind = kind
        self.field = field
        self.reason = reason
        super().__init__(f"bad {kind} message: {field}: {reason}")


#: Integers anywhere in a message are ones every JSON reader holds exactly: a double has
#: 53 bits (10**400 would overflow every array and MCAP field it reached). Fields narrow it.
MAX_SAFE_INTEGER = 2**53 - 1
INT_RANGE = (-MAX_SAFE_INTEGER, MAX_SAFE_INTEGER)


def now_us() -> int:
    """A message's ``stamp_us``: Unix epoch time in µs (exact in a double until 2255)."""
    return time.time_ns() // 1000


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token}")


def _finite_float(text: str) -> float | int:
    """A number with a fraction or exponent; an integral one that is exact (``3.0``,
    ``1e3``) is the integer it equals, as every JSON Schema validator takes it."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text} overflows")
    if value.is_integer() and abs(value) <= MAX_SAFE_INTEGER:
        return int(value)
    return value


def _safe_int(text: str) -> int:
    if len(text) > 17:  # longer than any safe integer: refused before converting it
        raise ValueError(f"integer of {len(text)} digits, outside ±(2**53 - 1)")
    value = int(text)
    if not INT_RANGE[0] <= value <= INT_RANGE[1]:
        raise ValueError(f"integer {text} outside ±(2**53 - 1)")
    return value


#: Deepest nesting of arrays and objects in any message (a run's path, in its spec, is 4).
MAX_JSON_DEPTH = 8


def _depth_within(value: Any, limit: int) -> bool:
    """Whether arrays and objects nest at most ``limit`` deep (level by level, no recursion)."""
    level, depth = [value], 0
    while containers := [node for node in level if isinstance(node, dict | list)]:
        depth += 1
        if depth > limit:
            return False
        level = [child for node in containers for child in (
            node.values() if isinstance(node, dict) else node)]  # fmt: skip
    return True


def json_nodes(payload: bytes) -> int:
    """An upper bound on the strings, arrays and objects of a JSON text (bytes scanned, not
    parsed: a few ms for 4 MB)."""
    return payload.count(b'"') // 2 + payload.count(b"[") + payload.count(b"{")


class MemberTwiceError(ValueError):
    """A JSON object names a member twice."""


def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """An object's members, each name once: ``json.loads`` keeps the last of two equal names
    where other parsers keep the first or refuse, so a message with one means different
    things to different readers (:class:`MemberTwiceError`)."""
    value = dict(pairs)
    if len(value) != len(pairs):
        names = [name for name, _ in pairs]
        twice = next(name for i, name in enumerate(names) if name in names[:i])
        raise MemberTwiceError(f"member {twice!r} given twice")
    return value


def parse_json(payload: bytes) -> Any:
    """UTF-8 JSON (no byte-order mark, not UTF-16 or UTF-32, which ``json.loads`` would
    guess) with a member name twice in an object, NaN, Infinity, overflowing numbers,
    integers outside ±(2**53 - 1), nesting deeper than :data:`MAX_JSON_DEPTH` and, in a
    text above
    :data:`SMALL_JSON_BYTES`, more than :data:`MAX_JSON_NODES` strings, arrays and objects
    refused: ValueError."""
    if payload.startswith(b"\xef\xbb\xbf"):
        raise ValueError("a byte-order mark: messages are UTF-8 without one")
    if len(payload) > SMALL_JSON_BYTES and (nodes := json_nodes(payload)) > MAX_JSON_NODES:
        raise ValueError(f"{nodes} strings, arrays and objects, over {MAX_JSON_NODES}")
    text = payload.decode("utf-8")  # UnicodeDecodeError is a ValueError
    try:
        value = json.loads(
            text,
            object_pairs_hook=unique_keys,
            parse_constant=_reject_constant,
            parse_float=_finite_float,
            parse_int=_safe_int,
        )
    except RecursionError:
        value = None
    else:
        if _depth_within(value, MAX_JSON_DEPTH):
            return value
    raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")


#: Schema files generated from the library's types (a test holds them current).
GENERATED = {"run_spec.json": "cotransport.spec:RunSpec"}


def generated_schema(name: str) -> dict[str, Any]:
    """The JSON Schema of a generated file, from the pydantic model it documents."""
    from importlib import import_module

    module, _, attr = GENERATED[name].partition(":")
    model = getattr(import_module(module), attr)
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "$id": f"cotransport:{name}",
        **model.model_json_schema(),
    }


def _inline(node: Any, documents: dict[str, dict[str, Any]], root: dict[str, Any]) -> Any:
    """Replace ``{"$ref": "other.json#/definitions/x"}`` and ``#/...`` refs by their targets."""
    if isinstance(node, list):
        return [_inline(v, documents, root) for v in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        ref = node["$ref"]
        target_doc, _, pointer = ref.partition("#")
        doc = documents[target_doc] if target_doc else root
        target: Any = doc
        for part in filter(None, pointer.strip("/").split("/")):
            target = target[part]
        extra = {k: v for k, v in node.items() if k != "$ref"}
        return {**_inline(target, documents, doc), **extra}
    return {k: _inline(v, documents, root) for k, v in node.items() if k != "$defs"}


def load_schemas(directory: Path | None = None) -> dict[str, dict[str, Any]]:
    """Every message schema by kind, references inlined (plain draft-07 documents)."""
    directory = directory or schema_dir()
    documents = {
        path.name: json.loads(path.read_text()) for path in sorted(directory.glob("*.json"))
    }
    return {
        kind: _inline(documents[f"{kind}.json"], documents, documents[f"{kind}.json"])
        for kind in KINDS
    }


#: Rejections logged per kind and second at most: a flood of bad messages must not become
#: a flood of log lines (the count goes on; :meth:`Contract.summary` has it all).
REJECTIONS_LOGGED_PER_S = 10


class Payload(Protocol):
    """What carries a message: ``bytes``, or a Zenoh ``ZBytes`` (sized, copied on demand)."""

    def __len__(self) -> int: ...

    def __bytes__(self) -> bytes: ...


def max_bytes(kind: str) -> int:
    """The largest payload of ``kind`` (bytes)."""
    return MAX_BYTES_OF.get(kind, MAX_PAYLOAD_BYTES)


class Contract:
    """Compiled validators of every message kind, and counts of what was rejected."""

    def __init__(self, directory: Path | None = None) -> None:
        self.schemas = load_schemas(directory)
        self._validators: dict[str, Callable[[Any], Any]] = {
            kind: fastjsonschema.compile(schema) for kind, schema in self.schemas.items()
        }
        self.rejected: Counter[str] = Counter()
        self._logged: dict[str, tuple[int, int]] = {}  # topic -> (second, lines in it)

    def report(self, log: logging.Logger, exc: BadMessage) -> None:
        """Log a rejection, at most :data:`REJECTIONS_LOGGED_PER_S` a second per kind."""
        if self.may_log(exc.kind):
            log.warning("%s (rejected so far: %d)", exc, self.rejected[exc.kind])

    def may_log(self, topic: str) -> bool:
        """Whether a line about ``topic`` may be logged now: at most
        :data:`REJECTIONS_LOGGED_PER_S` a second each (a flood must not flood the log)."""
        second = int(time.monotonic())
        start, lines = self._logged.get(topic, (second, 0))
        if start != second:
            start, lines = second, 0
        self._logged[topic] = (start, lines + 1)
        return lines < REJECTIONS_LOGGED_PER_S

    def summary(self) -> str:
        """Every kind's rejections so far, for a service's last log line."""
        counts = ", ".join(f"{kind} {n}" for kind, n in sorted(self.rejected.items()))
        return f"messages rejected: {counts or 'none'}"

    def validate(self, kind: str, message: Any) -> dict[str, Any]:
        """Check a decoded message against its schema; returns it."""
        try:
            self._validators[kind](message)
        except fastjsonschema.JsonSchemaValueException as exc:
            field = (exc.name or "data").removeprefix("data").lstrip(".") or "$"
            raise BadMessage(kind, field, exc.message) from None
        return message

    def take(self, kind: str, payload: Payload, limit: int | None = None) -> bytes:
        """The bytes of a payload no larger than ``kind`` allows (and ``limit``, if given),
        checked before anything is copied or read. Raises BadMessage (and counts it)."""
        most = max_bytes(kind) if limit is None else min(limit, max_bytes(kind))
        if len(payload) > most:
            self.rejected[kind] += 1
            raise BadMessage(kind, "$", f"{len(payload)} bytes, over {most}")
        return payload if isinstance(payload, bytes) else bytes(payload)

    def decode(self, kind: str, payload: bytes) -> dict[str, Any]:
        """Size, JSON, finiteness, schema. Raises BadMessage (and counts it)."""
        try:
            if len(payload) > max_bytes(kind):
                raise BadMessage(kind, "$", f"{len(payload)} bytes, over {max_bytes(kind)}")
            try:
                message = parse_json(payload)
            except (ValueError, UnicodeDecodeError) as exc:
                raise BadMessage(kind, "$", f"not JSON: {exc}") from None
            return self.validate(kind, message)
        except BadMessage:
            self.rejected[kind] += 1
            raise

    def decode_frame(self, kind: str, payload: bytes) -> Frame:
        """A frame (:mod:`~cotransport.wire.frames`): size, header JSON and schema, arrays.
        Raises BadMessage (and counts it)."""
        try:
            if len(payload) > MAX_PAYLOAD_BYTES:
                raise BadMessage(kind, "$", f"{len(payload)} bytes, over {MAX_PAYLOAD_BYTES}")
            try:
                text, offset = frames.split(payload)
                header = self.validate(kind, parse_json(text))
                return Frame(header, frames.arrays_of(kind, header, payload, offset))
            except frames.FrameError as exc:
                raise BadMessage(kind, exc.field, exc.reason) from None
            except (ValueError, UnicodeDecodeError) as exc:
                raise BadMessage(kind, "$", f"header not JSON: {exc}") from None
        except BadMessage:
            self.rejected[kind] += 1
            raise

    def encode_frame(
        self,
        kind: str,
        header: dict[str, Any],
        arrays: Sequence[tuple[str, FloatArray]],
        check: bool = True,
    ) -> bytes:
        """A frame of ``header``'s fields and ``arrays`` (their layout must be the kind's;
        with ``check`` the header is validated first, like :meth:`encode`)."""
        payload = frames.pack(header, arrays, self._dumps(kind))
        if check:
            self.decode_frame(kind, payload)
        return payload

    def _dumps(self, kind: str) -> Callable[[dict[str, Any]], bytes]:
        def dumps(message: dict[str, Any]) -> bytes:
            try:
                return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
            except ValueError:
                raise BadMessage(kind, "$", "non-finite number (refused on the way out)") from None

        return dumps

    def encode(self, kind: str, message: dict[str, Any], check: bool = True) -> bytes:
        """Serialize a message, validated first unless ``check`` is False (the per-step
        worker traffic, built from arrays already checked; receivers validate anyway).
        Non-finite numbers are refused either way."""
        if check:
            self.validate(kind, message)
        try:
            return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        except ValueError:
            raise BadMessage(kind, "$", "non-finite number (refused on the way out)") from None


def pack_array(array: FloatArray) -> dict[str, Any]:
    """A float64 array as ``{"shape", "base64"}`` (little-endian)."""
    data = np.ascontiguousarray(array, dtype="<f8")
    return {"shape": list(data.shape), "base64": base64.b64encode(data.tobytes()).decode()}


def unpack_array(
    obj: dict[str, Any],
    kind: str,
    field: str,
    shape: tuple[int | None, ...],
    allow_inf: bool = False,
) -> FloatArray:
    """Decode a ``float64_array`` of the expected shape (None: any length); no NaN, and no
    infinity unless ``allow_inf``."""
    declared = tuple(obj["shape"])
    if len(declared) != len(shape) or any(
        n is not None and n != m for n, m in zip(shape, declared, strict=True)
    ):
        raise BadMessage(kind, field, f"shape {list(declared)}, expected {list(shape)}")
    try:
        raw = base64.b64decode(obj["base64"], validate=True)
    except ValueError:
        raise BadMessage(kind, field, "not base64") from None
    if len(raw) != 8 * math.prod(declared):
        raise BadMessage(kind, field, f"{len(raw)} bytes for shape {list(declared)}")
    array = np.frombuffer(raw, dtype="<f8").reshape(declared).astype(np.float64)
    bad = np.isnan(array) if allow_inf else ~np.isfinite(array)
    if bad.any():
        raise BadMessage(kind, field, "non-finite values")
    return array


def write_generated(directory: Path | None = None) -> list[Path]:
    """Write every generated schema file (after a change of the types they document)."""
    directory = directory or schema_dir()
    written = []
    for name in GENERATED:
        path = directory / name
        path.write_text(json.dumps(generated_schema(name), indent=2, ensure_ascii=False) + "\n")
        written.append(path)
    return written


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m cotransport.wire.messages --write")
    for written in write_generated():
        print(f"wrote {written}")
