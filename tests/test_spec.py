"""The run specification: one declaration, from which every entry point is derived."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cotransport.apps.cli import GRID_FIELDS, build_parser
from cotransport.apps.options import PREFIX, add_spec_arguments, spec_from_args
from cotransport.errors import ParameterError
from cotransport.numerics.actuators import FETCH, IDEAL
from cotransport.numerics.candidates import (
    DEFAULT_DESIGN,
    DESIGNS,
    CandidateDesign,
    DesignName,
    Sampling,
)
from cotransport.services.planner.models import RunCreate
from cotransport.services.planner.service import build_parser as planner_parser
from cotransport.spec import MAX_GRID_CELLS, TABLE1_RUN, Experiment, Grid, Reference, RunSpec
from cotransport.wire.messages import GENERATED, generated_schema, schema_dir

#: Every field away from its default: what the entry-point tests send (tests/api).
OFF_DEFAULT: dict[str, Any] = {
    "trajectory": "B",
    # a path of one's own (it replaces B): 40 poses, 1.5 cm a step along x, a slow turn
    "path": [[0.015 * i, 0.0005 * i * i / 40, 0.0, 0.0, 0.0, 0.005 * i] for i in range(40)],
    # a recorded human (replayed by the sim): the path with the handle 2 mm a step higher
    "human": "recorded",
    "human_recording": [[0.015 * i, 0.0, 0.002 * i, 0.0, 0.0, 0.004 * i] for i in range(40)],
    "reference": "predicted",
    "algorithms": ["pPO-HU", "PO-NHU"],
    "trials": 2,
    "seed": 7,
    "Q": 500.0,
    "R": 2.0,
    "q": 0.7,
    "sigma": "literal",
    "Sigma": [[1e-4, 0.0, 0.0], [0.0, 2e-4, 0.0], [0.0, 0.0, 1e-4]],
    "kappa": 2.0,
    "horizon": 4,
    "candidates": 6,
    "sampling": "random",
    "radius": 0.03,
    "period": 3,
    "score_error": "current",
    "n_points": 30,
    "backend": "mujoco",
    "clock": "realtime",
    # actuators of one's own (JSON, as a settings file holds them), planned for as they come
    "actuators": {"wheel_speed": 1.0, "acceleration": [1.5] * 9, "latency_steps": 1, "lag_s": 0.02},
    "compensation": False,
}


def flags(values: dict[str, Any]) -> list[str]:
    """The command-line flags of a specification's fields."""
    out = []
    for name, value in values.items():
        text = ",".join(value) if name == "algorithms" else value
        out += ["--" + name.replace("_", "-"), text if isinstance(text, str) else json.dumps(text)]
    return out


#: Fields OFF_DEFAULT leaves at their default: path_shown needs a tracked human, who walks
#: one trial of one algorithm (OFF_DEFAULT runs two of two); a named design excludes the
#: sampling and radius OFF_DEFAULT gives (test_a_named_design_or_a_sampling).
TRACKED_ONLY = {"path_shown", "design"}


def test_off_default_covers_every_field_away_from_its_default() -> None:
    assert set(OFF_DEFAULT) == set(RunSpec.model_fields) - TRACKED_ONLY
    spec, default = RunSpec(**OFF_DEFAULT), RunSpec()
    for name in set(RunSpec.model_fields) - TRACKED_ONLY:
        assert getattr(spec, name) != getattr(default, name), name


def _spec_dests(parser: argparse.ArgumentParser) -> set[str]:
    found = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        if action.dest.startswith(PREFIX):
            found.add(action.dest.removeprefix(PREFIX))
    return found


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices[name]
    raise KeyError(name)


@pytest.mark.parametrize(
    ("parser", "command", "excluded"),
    [
        (build_parser, "run", set()),
        (build_parser, "stack", set()),
        (build_parser, "table1", {*GRID_FIELDS, "path"}),
        (planner_parser, "run", set()),
    ],
)
def test_every_field_is_a_flag_of_every_command(
    parser: Any, command: str, excluded: set[str]
) -> None:
    dests = _spec_dests(_subparser(parser(), command))
    assert dests == set(RunSpec.model_fields) - excluded


def test_every_field_is_in_the_http_body_and_the_setup_message() -> None:
    body = RunCreate.model_json_schema()["properties"]
    assert set(RunSpec.model_fields) <= set(body)
    for name, field in RunSpec.model_fields.items():
        assert body[name].get("description") == field.description, name
    # the message a sim or a predictor validates carries the whole specification
    stored = json.loads((schema_dir() / "run_spec.json").read_text())
    assert set(stored["properties"]) == set(RunSpec.model_fields)


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_generated_schema_files_are_current(name: str) -> None:
    """Regenerate with: python -m cotransport.wire.messages --write"""
    stored = json.loads((schema_dir() / name).read_text())
    assert stored == generated_schema(name)


def test_flags_parse_into_the_specification() -> None:
    parser = argparse.ArgumentParser()
    add_spec_arguments(parser)
    spec = spec_from_args(parser.parse_args(flags(OFF_DEFAULT)))
    assert spec == RunSpec(**OFF_DEFAULT)
    matrix = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).tolist()
    spec = spec_from_args(parser.parse_args(["--Q", json.dumps(matrix), "--horizon", "null"]))
    np.testing.assert_array_equal(spec.weights().Q, np.diag([1.0, 2, 3, 4, 5, 6]))
    assert spec.horizon_steps == 8


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--q", "-1"], "--q"),
        (["--algorithms", "PO-HU,XX"], "variant"),
        (["--reference", "predicted", "--horizon", "50"], "--horizon"),
        (["--Q", "[[1, 0], [0, 1]]"], "--Q"),
        (["--R", "0"], "--R"),
        (["--Sigma", "[[1, 0, 0], [0, -1, 0], [0, 0, 1]]"], "positive semi-definite"),
        (["--seed", str(2**53)], "--seed"),
        (["--algorithms", "PO-HU,PO-HU"], "twice"),
        (["--actuators", "/nonexistent/fetch.json"], "actuators"),
        (["--actuators", '{"latency_steps": 11}'], "--actuators"),
        (["--actuators", '{"lag_s": -1}'], "--actuators"),
        (["--actuators", '{"speed": [1, 2]}'], "--actuators"),
    ],
)
def test_bad_values_name_the_flag(argv: list[str], named: str) -> None:
    parser = argparse.ArgumentParser()
    add_spec_arguments(parser)
    with pytest.raises(ParameterError, match=named):
        spec_from_args(parser.parse_args(argv))


def test_actuators_from_a_preset_or_a_settings_file(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_spec_arguments(parser)
    assert spec_from_args(parser.parse_args([])).actuator_model() == IDEAL
    assert spec_from_args(parser.parse_args(["--actuators", "fetch"])).actuator_model() == FETCH
    settings = tmp_path / "slow.json"
    settings.write_text(json.dumps({"latency_steps": 2, "acceleration": [0.5] * 9}))
    model = spec_from_args(parser.parse_args(["--actuators", str(settings)])).actuator_model()
    assert (model.name, model.latency_steps, model.acceleration) == ("custom", 2, (0.5,) * 9)
    assert model.wheel_speed is None  # left out: not modelled


def test_paper_defaults_and_derived_quantities() -> None:
    nominal, predicted = RunSpec(), RunSpec(reference=Reference.PREDICTED)
    assert (nominal.horizon_steps, predicted.horizon_steps) == (8, 3)  # the paper's H
    weights = RunSpec(Q=500, R=2, kappa=3).weights()
    np.testing.assert_array_equal(weights.Q, 500 * np.eye(6))
    np.testing.assert_array_equal(weights.R, 2 * np.eye(9))
    assert weights.kappa == 3
    np.testing.assert_allclose(np.diag(weights.Sigma), 0.4 * np.array([0.015, 0.025, 0.015]) ** 2)
    override = np.diag([1e-4, 2e-4, 3e-4])
    spec = RunSpec(Sigma=override.tolist())
    np.testing.assert_array_equal(spec.weights().Sigma, override)  # the planner's Σ
    assert spec.human_sigma()[1, 1] == pytest.approx(0.4 * 0.025**2)  # the human's, from q
    config = RunSpec(**OFF_DEFAULT).planner_config(RunSpec(**OFF_DEFAULT).algorithms[0])
    assert (config.horizon, config.n_candidates, config.period) == (4, 6, 3)
    assert config.design == CandidateDesign.single(Sampling.RANDOM, 0.03)
    assert config.score_error.value == "current"
    # ours beyond Table I, the paper's in it (and in an experiment's run unless given)
    assert RunSpec().candidate_design() == DESIGNS[DEFAULT_DESIGN]
    assert DEFAULT_DESIGN is not DesignName.PAPER
    assert RunSpec(sampling="random").candidate_design().parts[0].radius_rad == 0.05
    assert RunSpec(radius=0.04).candidate_design() == CandidateDesign.single(
        Sampling.NULLSPACE, 0.04
    )
    table1 = Experiment.model_validate({"run": {"trials": 5}}).run
    assert (table1.design, len(table1.algorithms), table1.trials) == (DesignName.PAPER, 4, 5)
    assert table1.candidate_design() == CandidateDesign.single(Sampling.RANDOM, 0.05)


def test_a_named_design_or_a_sampling() -> None:
    spec = RunSpec(design="nullspace")
    assert spec.candidate_design() == CandidateDesign.single(Sampling.NULLSPACE, 0.02)
    assert spec.design_name == "nullspace"
    assert RunSpec(sampling="ring", radius=0.05).design_name == "ring ρ = 0.05"
    with pytest.raises(ValueError, match="not both"):
        RunSpec(design="paper", sampling="random")
    # a design given in either form replaces Table I's as a whole
    given = Experiment.model_validate({"run": {"sampling": "nullspace", "radius": 0.05}}).run
    assert (given.design, given.candidate_design().parts[0].radius_rad) == (None, 0.05)
    named = Experiment.model_validate({"run": {"design": "rings"}}).run
    assert named.candidate_design() == DESIGNS[DesignName.RINGS]
    # null is the default's: a whole RunSpec dumped (every field, null included) keeps the paper's
    dumped = RunSpec(trials=3).model_dump(mode="json")
    assert dumped["design"] is None
    assert Experiment.model_validate({"run": dumped}).run.design == DesignName.PAPER
    parser = argparse.ArgumentParser()
    add_spec_arguments(parser, defaults=TABLE1_RUN)
    for argv, design in (
        ([], DESIGNS[DesignName.PAPER]),
        (["--design", "nullspace"], DESIGNS[DesignName.NULLSPACE]),
        (["--sampling", "ring"], CandidateDesign.single(Sampling.RING, 0.02)),
    ):
        assert spec_from_args(parser.parse_args(argv), TABLE1_RUN).candidate_design() == design
    with pytest.raises(ParameterError, match="design"):
        spec_from_args(parser.parse_args(["--design", "wide"]))


def test_table1_grid_is_the_papers() -> None:
    cells = Experiment().cells()
    assert len(cells) == 16
    assert [c.key for c in cells[:5]] == [
        "A_P_Q1000_q0.4",
        "A_P_Q1000_q0.7",
        "A_P_Q500_q0.4",
        "A_P_Q500_q0.7",
        "A_N_Q1000_q0.4",
    ]
    assert {c.spec.horizon_steps for c in cells if c.name.endswith("_P")} == {3}
    assert {c.spec.horizon_steps for c in cells if c.name.endswith("_N")} == {8}
    with pytest.raises(ValueError, match="horizon"):  # a cell that could not run
        Experiment(run=RunSpec(horizon=20))


def test_cell_keys_are_exact_and_a_grid_is_bounded() -> None:
    """Keys tell apart what ``:g`` prints alike (they name unit files), the paper's values
    keep their short names, a value listed twice or a grid past the limit is refused."""
    grid = Grid(trajectory=["A"], reference=["nominal"], Q=[1000, 1000.5], q=[0.4, 0.4000001])
    keys = [c.key for c in Experiment(grid=grid).cells()]
    assert keys == [
        "A_N_Q1000_q0.4",
        "A_N_Q1000_q0.4000001",
        "A_N_Q1000.5_q0.4",
        "A_N_Q1000.5_q0.4000001",
    ]
    with pytest.raises(ValueError, match="listed twice"):
        Grid(Q=[1000, 1000.0])
    with pytest.raises(ValueError, match=f"at most {MAX_GRID_CELLS}"):
        Grid(Q=[float(c) for c in range(1, 100)])  # 2 x 2 x 99 x 2 cells
    assert Grid(Q=[float(c) for c in range(1, 33)]).cell_count() == MAX_GRID_CELLS
