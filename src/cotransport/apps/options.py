"""Command-line options derived from the run specification: one flag per :class:`RunSpec` field.

``--trajectory B --Q 500 --n-points 80``: the flag is the field's name (``_`` as ``-``), its
help the field's description, its default the field's (or the command's own). A value is
read as JSON where it parses (numbers, ``null``, matrices such as ``--Q '[[...], ...]'``),
else as text; ``--algorithms`` takes a comma-separated list. Validation is the model's, so a
bad value is refused with the same message the HTTP API gives, naming the flag.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Mapping
from enum import Enum
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cotransport.errors import ParameterError, RefusedValueError, UnknownNameError
from cotransport.numerics.trajectories import TrajectoryName, read_path_csv
from cotransport.spec import ActuatorName, HumanSource, RunSpec, over_defaults

#: The namespace attribute of field ``name`` (kept apart from the command's own options).
PREFIX = "spec."
#: Fields given as comma-separated lists.
LISTS = frozenset({"algorithms"})


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _default(name: str) -> Any:
    field = RunSpec.model_fields[name]
    value = field.get_default(call_default_factory=True)
    if isinstance(value, list):
        return ",".join(v.value if isinstance(v, Enum) else str(v) for v in value)
    return value.value if isinstance(value, Enum) else value


def add_spec_arguments(
    parser: argparse.ArgumentParser,
    exclude: Iterable[str] = (),
    defaults: Mapping[str, Any] | None = None,
) -> None:
    """Add a flag for every RunSpec field but ``exclude``; ``defaults`` override the
    model's in the help text (pass the same mapping to :func:`spec_from_args`)."""
    shown = {**{n: _default(n) for n in RunSpec.model_fields}, **(defaults or {})}
    group = parser.add_argument_group("the run (fields of RunSpec, docs in the HTTP API's /docs)")
    for name, field in RunSpec.model_fields.items():
        if name in exclude:
            continue
        default = shown[name]
        if isinstance(default, list):
            default = ",".join(str(getattr(v, "value", v)) for v in default)
        group.add_argument(
            flag(name),
            dest=PREFIX + name,
            default=argparse.SUPPRESS,
            metavar=name.upper() if name not in ("Q", "R", "Sigma", "q") else name,
            help=f"{field.description} Default: {json.dumps(default)}.",
        )


def parse_value(name: str, text: str) -> Any:
    """A flag's text as the field's value: a list, JSON, or the text itself."""
    if name in LISTS:
        return [item.strip() for item in text.split(",") if item.strip()]
    try:
        return json.loads(text)
    except ValueError:
        return text


def read_settings(name: str, path: str) -> Any:
    """A JSON settings file given for field ``name`` (``--actuators FILE.json``)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ParameterError(
            name, "a preset's name or a readable JSON file", f"{path}: {exc}"
        ) from None


def given_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The RunSpec fields set on the command line, parsed. ``--trajectory`` takes a CSV
    file of one's own path too (``t,x,y,z,roll,pitch,yaw``): it becomes ``path``;
    ``--actuators`` a JSON file of settings (ActuatorSettings) beside its presets.

    Raises:
        ParameterError: a path or settings file that cannot be read or followed.
    """
    fields = {
        key.removeprefix(PREFIX): parse_value(key.removeprefix(PREFIX), value)
        for key, value in vars(args).items()
        if key.startswith(PREFIX)
    }
    chosen = fields.get("trajectory")
    if isinstance(chosen, str) and chosen not in set(TrajectoryName):
        fields["path"] = read_path_csv(fields.pop("trajectory"))
    actuators = fields.get("actuators")
    if isinstance(actuators, str) and actuators not in set(ActuatorName):
        fields["actuators"] = read_settings("actuators", actuators)
    human = fields.get("human")
    if isinstance(human, str) and human not in set(HumanSource):
        fields["human"] = HumanSource.RECORDED.value
        fields["human_recording"] = read_recording(human)
    return fields


def read_recording(path: str) -> list[list[float]]:
    """A recorded human: the human channel of an MCAP recording, or a CSV path file."""
    if path.endswith(".mcap"):
        from cotransport.runtime.recording import recorded_human  # needs the [recorder] extra

        return recorded_human(Path(path))
    try:
        return read_path_csv(path)
    except ParameterError as exc:
        raise ParameterError("human", exc.expected + " (or an MCAP recording)", exc.got) from None


def spec_from_args(
    args: argparse.Namespace, defaults: Mapping[str, Any] | None = None, **fixed: Any
) -> RunSpec:
    """The RunSpec of a command line: its flags over ``defaults`` over the model's.

    Raises:
        RefusedValueError: A value the model refuses; ``name`` is the flag.
    """
    return build_spec(over_defaults(defaults or {}, {**given_fields(args), **fixed}))


def build_spec(values: Mapping[str, Any]) -> RunSpec:
    """``RunSpec(**values)``; its first validation error raised naming the flag."""
    try:
        return RunSpec.model_validate(dict(values))
    except ValidationError as exc:
        raise refusal(exc, flag) from None


def refusal(exc: ValidationError, name_of: Any = str) -> RefusedValueError:
    """The first field a validation error is about, with its reason. For a field of two
    forms (a scale or a matrix) the reason is the one of the form that was given."""
    errors = exc.errors()
    if not errors[0]["loc"]:  # a check across fields names the one it is about: "human: ..."
        text = str(errors[0]["msg"]).removeprefix("Value error, ")
        field, _, reason = text.partition(": ")
        if field.isidentifier():
            return RefusedValueError(name_of(field), reason)
        return RefusedValueError("value", text)
    where = errors[0]["loc"][0]
    same = [e for e in errors if e["loc"] and e["loc"][0] == where]
    given_list = isinstance(same[0].get("input"), list)
    chosen = next(
        (e for e in same if given_list == str(e["loc"][1:2]).startswith("('list")), same[0]
    )
    message = str(chosen["msg"]).removeprefix("Value error, ")
    index = [str(p) for p in chosen["loc"][1:] if isinstance(p, int)]
    at = f" (at [{']['.join(index)}])" if index else ""
    return RefusedValueError(name_of(str(where)), message + at)


def trajectory_names(text: str) -> list[str]:
    """``--trajectory A,B``: built-in names, each once (spaces and empty items ignored)."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    known = [t.value for t in TrajectoryName]
    for name in names:
        if name not in known:
            raise UnknownNameError("trajectory", name, known)
    if not names or len(set(names)) != len(names):
        raise ParameterError("trajectory", "built-in names, each once", repr(text))
    return names


def add_trajectory_pair(parser: argparse.ArgumentParser) -> None:
    """``--trajectories SMOOTH,SHARP`` for the studies (scripts/): the paper's A,B by default."""

    def pair(text: str) -> list[str]:
        try:
            names = trajectory_names(text)
        except ParameterError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if len(names) != 2:
            raise argparse.ArgumentTypeError("two names, the smooth and the sharp trajectory")
        return names

    parser.add_argument(
        "--trajectories",
        type=pair,
        default=["A", "B"],
        help="the smooth and the sharp trajectory (slalom,meander: the first A and B)",
    )
