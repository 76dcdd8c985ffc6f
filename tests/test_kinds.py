"""The table of kinds is the one place a message kind is described: keys.md's tables are it
written out, every schema file is one of its kinds, and each schema's ``arrays`` pins the
names and the constant dimensions of the kind's layout."""

from __future__ import annotations

from typing import Any

import jsonschema
import pytest

from cotransport.wire import kinds
from cotransport.wire.frames import LAYOUTS, PER_LANE
from cotransport.wire.kinds import CHANNELS, KIND_LAYOUTS, Array, Layout
from cotransport.wire.messages import KINDS, load_schemas, schema_dir

#: A header's fields the layouts read, and a block's.
FIELDS: dict[str, Any] = {
    "lanes": 3,
    "horizon": 4,
    "problems": [{}, {}],
    "blocks": [
        {"trials": 2, "candidates": 5, "horizon": 4},
        {"trials": 1, "candidates": 7, "horizon": 2},
    ],
}
KEYS_MD = (schema_dir() / "keys.md").read_text()


def test_keys_md_holds_the_table() -> None:
    """Edit ``wire/kinds.py``, then paste ``kinds.key_table()`` and ``kinds.array_table()``
    into schemas/keys.md."""
    assert kinds.key_table() in KEYS_MD
    assert kinds.array_table() in KEYS_MD


def test_every_schema_file_is_a_kind_and_every_kind_has_one() -> None:
    files = {p.stem for p in schema_dir().glob("*.json")} - {"common", "run_spec"}
    assert files == set(KIND_LAYOUTS) == set(KINDS)
    for channel in CHANNELS:
        assert {channel.kind, channel.reply} - {None} <= set(KINDS)


def arrays_of(layout: Layout) -> list[list[Any]]:
    return [[name, list(shape)] for name, shape in layout(FIELDS)]


@pytest.mark.parametrize("kind", sorted(LAYOUTS))
def test_each_schema_pins_its_layout(kind: str) -> None:
    """The schema takes the arrays the layout gives, and refuses them with any constant
    dimension changed or any name changed."""
    schema = jsonschema.Draft7Validator(load_schemas()[kind]["properties"]["arrays"])
    layout = LAYOUTS[kind]
    schema.validate(arrays_of(layout))
    for part in ("arrays", "per_problem", "per_block"):
        for i, array in enumerate(getattr(layout, part)):
            for d, dim in enumerate(array.shape):
                if isinstance(dim, int):
                    shape = (*array.shape[:d], dim + 1, *array.shape[d + 1 :])
                    changed = Array(array.name, shape)
                    with pytest.raises(jsonschema.ValidationError):
                        schema.validate(arrays_of(replaced(layout, part, i, changed)))
            renamed = Array(array.name + "x", array.shape)
            with pytest.raises(jsonschema.ValidationError):
                schema.validate(arrays_of(replaced(layout, part, i, renamed)))


def replaced(layout: Layout, part: str, i: int, array: Array) -> Layout:
    arrays = list(getattr(layout, part))
    arrays[i] = array
    return Layout(**{**layout.__dict__, part: tuple(arrays)})


def test_what_derives_from_the_table() -> None:
    assert PER_LANE == ("robot_state", "human_observation", "reference_horizon", "command")
    assert kinds.PLANNER_WAITS_FOR == {
        "state": "robot_state",
        "human": "human_observation",
        "horizon": "reference_horizon",
    }
    assert kinds.kind_of_key("cotransport/fetch0/events") == "run_event"
    assert kinds.kind_of_key("cotransport/fetch0/robot/setup") is None  # a query's
    assert kinds.kind_of_key("elsewhere/fetch0/state") is None
    assert kinds.qos_of_key("cotransport/fetch0/events") is kinds.Qos.EVENTS
    assert kinds.qos_of_key("cotransport/fetch0/command") is kinds.Qos.CONTROL
