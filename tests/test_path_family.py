"""The seeded path families: drawn from their seed alone, within the robot's and the CSV's rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cotransport.numerics import path_family
from cotransport.numerics.path_family import (
    HELDOUT_SEED,
    KINDS,
    MAX_HEIGHT_M,
    MAX_YAW_RATE_RADPS,
    PACE_MPS,
    family,
    heldout_family,
    tuning_family,
    write_csv,
)
from cotransport.numerics.trajectories import DT_S, MAX_STEP_M, N_POINTS, read_path_csv
from cotransport.spec import RunSpec

ALL = tuning_family() + heldout_family()


def test_a_family_is_its_seed_alone() -> None:
    again = family(HELDOUT_SEED, 3, "heldout")
    for a, b in zip(heldout_family()[:3], again, strict=True):
        np.testing.assert_array_equal(a.offsets, b.offsets)
    other = family(HELDOUT_SEED + 1, 3, "heldout")
    assert not np.array_equal(other[0].offsets, again[0].offsets)


def test_the_held_out_family_is_apart_and_large_enough() -> None:
    held, tuned = heldout_family(), tuning_family()
    assert len(held) >= 20
    assert path_family.TUNING_SEED != HELDOUT_SEED
    assert {p.kind for p in held} == set(KINDS) == {p.kind for p in tuned}
    assert not {p.name for p in held} & {p.name for p in tuned}
    starts = {p.offsets[100:110].tobytes() for p in tuned}
    assert not any(p.offsets[100:110].tobytes() in starts for p in held)


@pytest.mark.parametrize("path", ALL, ids=[p.name for p in ALL])
def test_every_path_keeps_the_bounds(path: path_family.GeneratedPath) -> None:
    o = path.offsets
    assert o.shape == (N_POINTS, 6)
    np.testing.assert_array_equal(o[0], 0.0)
    assert PACE_MPS[0] <= path.pace_mps <= PACE_MPS[1]
    speed = np.linalg.norm(np.diff(o[:, :2], axis=0), axis=1) / DT_S
    assert speed.max() <= 1.05 * path.pace_mps + 1e-9  # the planar pace, with the slope
    assert np.linalg.norm(np.diff(o[:, :3], axis=0), axis=1).max() <= MAX_STEP_M
    yaw_rate = np.abs(np.diff(o[:, 5])) / DT_S
    assert yaw_rate.max() <= MAX_YAW_RATE_RADPS * 1.01  # the bound, up to the integration
    assert np.abs(o[:, 2]).max() <= MAX_HEIGHT_M + 1e-12
    np.testing.assert_array_equal(o[:, 3:5], 0.0)  # held level
    step = np.diff(o[:, :2], axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.5 * path.pace_mps * DT_S
    heading = np.arctan2(step[:, 1], step[:, 0])  # the yaw along the path, either way walked
    mid = 0.5 * (o[1:, 5] + o[:-1, 5])
    off = np.abs((heading - mid + np.pi / 2) % np.pi - np.pi / 2)[moving]
    assert off.max() < 0.05


def test_stops_stop_and_reverse() -> None:
    stops = [p for p in ALL if p.kind == "stops"]
    for p in stops:  # the walk's direction against the path's heading
        step = np.diff(p.offsets[:, :2], axis=0)
        along = step[:, 0] * np.cos(p.offsets[1:, 5]) + step[:, 1] * np.sin(p.offsets[1:, 5])
        assert (np.abs(along[30:]) < 1e-3 * p.pace_mps).any() or (along < 0).any()
    assert any((np.diff(p.offsets[:, 0]) < 0).any() for p in stops)


def test_a_path_is_a_trajectory_file(tmp_path: Path) -> None:
    path = heldout_family()[5]
    rows = read_path_csv(write_csv(tmp_path / "p.csv", path.offsets))
    np.testing.assert_allclose(rows, path.offsets, atol=1e-8)
    spec = RunSpec(path=rows, trials=1)
    assert spec.points() == N_POINTS
