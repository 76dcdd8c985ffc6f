"""The wire contract against a validator the project did not write: ajv 8 (strict, draft-07)
under node, on generated valid and mutated messages of every kind.

Both read the same bytes: ``Contract``'s schema stage (``parse_json`` and the kind's schema)
and ajv after a strict UTF-8 decode and ``JSON.parse``. A disagreement is a message one
accepts and the other refuses: a receiver written from ``schemas/`` alone would behave
differently from ours. For frames the bytes are the header's (the arrays' own rules, a
byte length of 8 × the elements, are keys.md's and ``tests/test_contract.py``'s).

One difference is intended: an object naming a member twice. ``JSON.parse`` keeps the last,
other parsers the first or refuse; keys.md rule 9 makes it malformed, so ours must refuse
such a message whatever ajv says of the member it kept.
"""

from __future__ import annotations

import base64
import contextlib
import copy
import json
import random
import subprocess
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from cotransport.spec import RunSpec
from cotransport.wire import frames
from cotransport.wire.messages import (
    KINDS,
    MAX_JSON_DEPTH,
    BadMessage,
    Contract,
    MemberTwiceError,
    load_schemas,
    parse_json,
    schema_dir,
    unique_keys,
)
from test_contract import EXAMPLES, FRAMED

VALIDATOR = Path(__file__).parent / "node" / "validate.mjs"
#: A raw JSON token where a value was: numbers no double holds, names JSON has not.
RAW = "\u0000raw:"


def valid_messages() -> dict[str, dict[str, Any]]:
    """One valid message of every kind (a frame's header, with its ``arrays``)."""
    messages = {kind: copy.deepcopy(message) for kind, message in EXAMPLES.items()}
    for kind, (head, layout) in FRAMED.items():
        text, _ = frames.split(frames.pack(head, layout, lambda h: json.dumps(h).encode()))
        messages[kind] = json.loads(text)
    messages["run_event_started"] = {**EXAMPLES["run_event"], "kind": "started"}
    messages["setup_refused"] = {"ok": False, "service": "sim", "error": "busy", "busy": True}
    own_actuators = {"wheel_speed": 1.0, "acceleration": [1.5] * 9, "latency_steps": 1}
    messages["run_setup_actuators"] = {
        **EXAMPLES["run_setup"],
        "spec": RunSpec(actuators=own_actuators, compensation=False).model_dump(mode="json"),
    }
    return messages


def kind_of(name: str) -> str:
    other = {"run_event_started": "run_event", "setup_refused": "setup_reply"}
    return other.get(name, name.removesuffix("_actuators"))


def boundaries(schemas: dict[str, dict[str, Any]]) -> list[Any]:
    """Every bound the schemas name, and its neighbours: where validators disagree."""
    found: set[Any] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
                if isinstance(node.get(key), int | float):
                    bound = node[key]
                    found.update({bound, bound - 1, bound + 1, bound / 2})
                    if isinstance(bound, float):
                        found.update({bound * (1 + 1e-12), bound * (1 - 1e-12)})
            for key in ("maxLength", "maxItems", "maxProperties"):
                if isinstance(node.get(key), int):
                    found.add(("length", node[key]))
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(schemas)
    return sorted(found, key=repr)


def replacements(value: Any, bounds: list[Any], rng: random.Random) -> Iterator[Any]:
    """Values to put where ``value`` was."""
    yield from (None, True, 0, -1, 1, 0.5, -0.0, 3.0, "", "x", [], {}, [value], {"x": value})
    yield from (2**53 - 1, 2**53, 2**53 + 1, 2**63 - 1, 2**63, 2**64, -(2**63) - 1, 1e300)
    yield from (f"{RAW}{token}" for token in ("NaN", "Infinity", "1e400", "-1e400", "1" * 400))
    yield f"{RAW}{'[' * (MAX_JSON_DEPTH + 2)}{']' * (MAX_JSON_DEPTH + 2)}"
    yield f"{RAW}1.0e1"
    for bound in rng.sample(bounds, min(12, len(bounds))):
        if isinstance(bound, tuple):  # a length: a string and a list of it, and one more
            yield from ("a" * bound[1], "a" * (bound[1] + 1), [0] * (bound[1] + 1))
        else:
            yield bound
    if isinstance(value, str):
        yield from (value + "\n", "\n" + value, value + "\u0000", value * 3, value.upper())
        yield from (value[:-1] + "\u00e9", "\U0001f600" * 40, f'{RAW}"\\ud800{value}"')
    if isinstance(value, int | float) and not isinstance(value, bool):
        yield from (value + 1, value - 1, value * 10, float(value), -value)
    if isinstance(value, list) and value:
        yield from (value[:-1], value + value[-1:], value[::-1])


def paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every path to a value inside a message."""
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for key, value in items:
        yield (*prefix, key)
        yield from paths(value, (*prefix, key))


def put(message: Any, path: tuple[Any, ...], value: Any) -> Any:
    changed = copy.deepcopy(message)
    target = changed
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return changed


def drop(message: Any, path: tuple[Any, ...]) -> Any:
    changed = copy.deepcopy(message)
    target = changed
    for key in path[:-1]:
        target = target[key]
    del target[path[-1]]
    return changed


def dumps(message: Any) -> bytes:
    """JSON of a message, ``RAW`` strings written as the tokens they hold."""
    text = json.dumps(message, ensure_ascii=False)
    while RAW in text:
        start = text.index('"\\u0000raw:')
        end = text.index('"', start + 1)
        token = json.loads(text[start : end + 1]).removeprefix(RAW)
        text = text[:start] + token + text[end + 1 :]
    return text.encode()


def generated(seed: int = 7, per_kind: int = 700) -> list[tuple[str, bytes]]:
    """Valid messages, each mutated field by field and at the level of bytes."""
    rng = random.Random(seed)
    bounds = boundaries(load_schemas())
    cases: list[tuple[str, bytes]] = []
    for name, message in sorted(valid_messages().items()):
        kind = kind_of(name)
        own: list[bytes] = [dumps(message)]
        every = list(paths(message))
        for path in every:
            own.append(dumps(drop(message, path)))
            own.extend(dumps(put(message, path, v)) for v in replacements(
                _get(message, path), bounds, rng))  # fmt: skip
        for path in rng.sample(every, min(20, len(every))):  # two changes at once
            other = rng.choice(every)
            twice = put(message, path, rng.choice([0, "", 2**53, None]))
            with contextlib.suppress(KeyError, IndexError, TypeError):  # the path is gone
                own.append(dumps(put(twice, other, rng.choice([1, "x", -1, 2.5]))))
        text = dumps(message)
        own.extend([
            b"\xef\xbb\xbf" + text, text.decode().encode("utf-16"), text.decode().encode("utf-32"),
            text.decode().encode("utf-16-le"), text + b"x", text + b" \n", b" " + text,
            text[:-1], text.replace(b":", b": ", 1), b"[" + text + b"]", b"null", b"",
            text[:-1] + b',"robot":"x"}', text[:-1] + b',"extra":1}', b"\xff" + text,
        ])  # fmt: skip
        rng.shuffle(own)
        cases.extend((kind, payload) for payload in own[:per_kind])
    return cases


def _get(message: Any, path: tuple[Any, ...]) -> Any:
    for key in path:
        message = message[key]
    return message


def ours(contract: Contract, kind: str, payload: bytes) -> bool:
    try:
        contract.validate(kind, parse_json(payload))
    except (ValueError, BadMessage):
        return False
    return True


def names_a_member_twice(payload: bytes) -> bool:
    try:
        json.loads(payload, object_pairs_hook=unique_keys)
    except MemberTwiceError:
        return True
    except ValueError:  # not JSON at all: both refuse
        pass
    return False


def theirs(cases: list[tuple[str, bytes]]) -> list[dict[str, Any]]:
    lines = "".join(
        json.dumps({"kind": kind, "base64": base64.b64encode(payload).decode()}) + "\n"
        for kind, payload in cases
    )
    done = subprocess.run(
        ["node", str(VALIDATOR), "messages", str(schema_dir())],
        input=lines, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    verdicts = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(verdicts) == len(cases)
    return verdicts


def test_ajv_and_contract_agree_on_every_generated_message() -> None:
    contract = Contract()
    cases = generated()
    verdicts = theirs(cases)
    twice = [(kind, p) for kind, p in cases if names_a_member_twice(p)]
    assert len(twice) >= 3  # kinds with a "robot" member, where the mutation was drawn
    assert not any(ours(contract, kind, payload) for kind, payload in twice)
    disagreements = [
        (kind, payload[:300], verdict["error"])
        for (kind, payload), verdict in zip(cases, verdicts, strict=True)
        if verdict["ok"] != ours(contract, kind, payload) and not names_a_member_twice(payload)
    ]
    accepted = Counter(kind for (kind, _), v in zip(cases, verdicts, strict=True) if v["ok"])
    refused = Counter(kind for (kind, _), v in zip(cases, verdicts, strict=True) if not v["ok"])
    print(f"{len(cases)} messages: accepted {dict(accepted)}, refused {dict(refused)}")
    assert not disagreements, f"{len(disagreements)} disagreements, first: {disagreements[:5]}"
    for kind in KINDS:  # both sides of the line were tried for every kind
        assert accepted[kind] >= 3, (kind, accepted[kind])
        assert refused[kind] >= 50, (kind, refused[kind])


def test_refusals_name_the_field() -> None:
    """Every refusal by the schema stage is a BadMessage naming where (never another
    exception), whatever the generated message holds."""
    contract = Contract()
    refusals: list[tuple[str, BadMessage]] = []
    for kind, payload in generated(seed=11, per_kind=300):
        try:
            contract.decode(kind, payload)
        except BadMessage as exc:
            refusals.append((kind, exc))
    assert len(refusals) > 2000
    assert all(exc.kind == kind and exc.field for kind, exc in refusals)
    assert sum(exc.field != "$" for _, exc in refusals) > 1000  # a field, not the whole
