"""LSTM human-pose predictor: shapes, determinism, invariance, weights file, accuracy."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import torch

from cotransport.errors import ParameterError
from cotransport.numerics.closed_loop import HorizonSource
from cotransport.numerics.prediction import (
    ConstantVelocity,
    LstmPredictor,
    WeightsFileError,
    add_subcommands,
    synthetic_walks,
    train,
)
from cotransport.numerics.prediction.defaults import DEFAULT_WEIGHTS
from cotransport.numerics.prediction.evaluation import (
    VELOCITY_STEPS,
    best_velocity_steps,
    predictions,
    rmse_table,
)
from cotransport.numerics.prediction.network import FusedLstm, history_features
from cotransport.numerics.prediction.predictor import padded_history
from cotransport.numerics.prediction.synthetic import (
    HELD_OUT_STREAM,
    SPEED_RANGE_MPS,
    TRAIN_STREAM,
)

SEED = 7


@pytest.fixture(scope="module")
def predictor() -> LstmPredictor:
    return LstmPredictor(8)


@pytest.fixture(scope="module")
def walks() -> np.ndarray:
    """Realized held-out walks (6, 120, 6)."""
    return synthetic_walks(SEED, 6, 120, HELD_OUT_STREAM).realized


def rotate_about_z(poses: np.ndarray, angle: float, shift: np.ndarray) -> np.ndarray:
    """World poses (..., 6) turned by ``angle`` about the vertical, then shifted."""
    c, s = np.cos(angle), np.sin(angle)
    out = poses.copy()
    out[..., 0] = c * poses[..., 0] - s * poses[..., 1]
    out[..., 1] = s * poses[..., 0] + c * poses[..., 1]
    out[..., :3] += shift
    out[..., 5] += angle
    return out


def test_shape_and_first_row(predictor: LstmPredictor, walks: np.ndarray) -> None:
    source: HorizonSource = predictor
    for step in (0, 5, 50):
        observed = walks[:, : step + 1]
        out = source.horizon(step, observed)
        assert out.shape == (len(walks), 9, 6)
        assert out.dtype == np.float64
        np.testing.assert_array_equal(out[:, 0], observed[:, -1])
    short = LstmPredictor(3).horizon(50, walks[:, :51])
    assert short.shape == (len(walks), 4, 6)
    np.testing.assert_allclose(short, predictor.horizon(50, walks[:, :51])[:, :4], atol=1e-12)


def test_roll_pitch_held_and_prediction_moves_forward(
    predictor: LstmPredictor, walks: np.ndarray
) -> None:
    out = predictor.horizon(60, walks[:, :61])
    np.testing.assert_array_equal(out[:, 1:, 3:5], np.repeat(out[:, :1, 3:5], 8, axis=1))
    # after the start ramp the walk goes on at SPEED_RANGE_MPS: 8 steps cover 8 τ times it
    travelled = np.linalg.norm(out[:, -1, :2] - out[:, 0, :2], axis=1)
    slowest, fastest = (8 * 0.1 * v for v in SPEED_RANGE_MPS)
    assert np.all((travelled > 0.4 * slowest) & (travelled < 1.4 * fastest))


def test_deterministic(predictor: LstmPredictor, walks: np.ndarray) -> None:
    first = predictor.horizon(40, walks[:, :41])
    np.testing.assert_array_equal(first, predictor.horizon(40, walks[:, :41]))
    np.testing.assert_array_equal(first, LstmPredictor(8).horizon(40, walks[:, :41]))


def test_batch_equals_one_at_a_time(predictor: LstmPredictor, walks: np.ndarray) -> None:
    batched = predictor.horizon(70, walks[:, :71])
    for i in range(len(walks)):
        alone = predictor.horizon(70, walks[i : i + 1, :71])
        np.testing.assert_allclose(alone[0], batched[i], rtol=0.0, atol=1e-13)  # float64


def test_history_padded_with_the_first_observation(
    predictor: LstmPredictor, walks: np.ndarray
) -> None:
    window = predictor.window
    observed = walks[:, :4]
    padded = np.concatenate([np.repeat(observed[:, :1], window - 4, axis=1), observed], axis=1)
    np.testing.assert_array_equal(
        predictor.horizon(3, observed), predictor.horizon(window - 1, padded)
    )
    np.testing.assert_array_equal(padded_history(observed, window), padded)
    # only the last window poses count
    longer = predictor.horizon(99, walks[:, :100])
    np.testing.assert_array_equal(
        longer, predictor.horizon(window - 1, walks[:, 100 - window : 100])
    )


def test_at_rest_predicts_rest(predictor: LstmPredictor) -> None:
    """A team that has not moved (step 0) is predicted to start slowly: the ramp from rest."""
    start = np.array([[[0.9, 0.0, 0.9, 0.0, 0.0, 0.0]]])
    out = predictor.horizon(0, start)
    assert np.linalg.norm(out[0, -1, :3] - start[0, 0, :3]) < 0.1


def test_invariant_to_translation_and_heading(predictor: LstmPredictor, walks: np.ndarray) -> None:
    """Turning and shifting the observed walk turns and shifts the prediction alike."""
    angle, shift = 2.3, np.array([3.0, -1.5, 0.2])
    turned = rotate_about_z(walks[:, :51], angle, shift)
    np.testing.assert_allclose(
        predictor.horizon(50, turned),
        rotate_about_z(predictor.horizon(50, walks[:, :51]), angle, shift),
        atol=2e-6,
    )


def test_yaw_wrapped_by_the_source_changes_nothing(
    predictor: LstmPredictor, walks: np.ndarray
) -> None:
    """A walk turned to yaw near π, fed with yaw wrapped to (−π, π], predicts the same."""
    turned = rotate_about_z(walks[:, :51], np.pi - walks[0, 40, 5], np.zeros(3))
    wrapped = turned.copy()
    wrapped[..., 5] = np.pi - np.mod(np.pi - wrapped[..., 5], 2 * np.pi)
    assert np.any(wrapped[..., 5] != turned[..., 5])
    a, b = predictor.horizon(50, turned), predictor.horizon(50, wrapped)
    np.testing.assert_allclose(a[..., :5], b[..., :5], atol=1e-9)
    yaw_gap = np.mod(a[..., 5] - b[..., 5] + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(yaw_gap, 0.0, atol=1e-9)


def test_fused_forward_equals_the_module(predictor: LstmPredictor, walks: np.ndarray) -> None:
    history = np.stack([padded_history(walks[:, : t + 1], predictor.window) for t in (0, 30, 90)])
    histories = history.reshape(-1, predictor.window, 6)
    with torch.inference_mode():
        fused = FusedLstm(predictor.network)(torch.from_numpy(history_features(histories, float)))
        module = predictor.network(torch.from_numpy(history_features(histories)))
    torch.testing.assert_close(fused.float(), module, rtol=0.0, atol=2e-5)


def test_beats_constant_velocity_on_held_out_walks(predictor: LstmPredictor) -> None:
    """On held-out walks (not trained on), against the best velocity window for each H."""
    held_out = synthetic_walks(SEED, 24, 200, HELD_OUT_STREAM)
    p = predictions(predictor, held_out)
    for horizon, margin in ((3, 0.97), (8, 0.9)):
        table = rmse_table(p, horizon, best_velocity_steps(p, horizon))
        assert table["lstm"] < margin * table["const_velocity"], table
        # and most of what a predictor can reduce (above the conditional mean) is gone
        assert table["lstm_excess"] < 0.6 * table["const_velocity_excess"], table
    assert set(p.const_velocity) == set(VELOCITY_STEPS)


def test_constant_velocity_baseline() -> None:
    """A straight walk at constant velocity is extrapolated exactly."""
    t = np.arange(30)[None, :, None]
    observed = np.zeros((1, 30, 6))
    observed[..., :3] = t * np.array([0.02, -0.01, 0.001])
    out = ConstantVelocity(4, n_velocity=5).horizon(29, observed)
    expected = (29 + np.arange(5))[:, None] * np.array([0.02, -0.01, 0.001])
    np.testing.assert_allclose(out[0, :, :3], expected, atol=1e-12)


@pytest.mark.parametrize(
    "observed",
    [
        np.zeros((2, 10, 6)),  # step + 1 = 11 rows expected
        np.zeros((2, 11, 5)),
        np.zeros((11, 6)),
        np.zeros((0, 11, 6)),
        np.array([[["a"] * 6] * 11]),
    ],
)
def test_misshapen_observations_refused(predictor: LstmPredictor, observed: np.ndarray) -> None:
    with pytest.raises(ParameterError) as info:
        predictor.horizon(10, observed)
    assert info.value.name == "observed"


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_observations_refused(
    predictor: LstmPredictor, walks: np.ndarray, bad: float
) -> None:
    observed = walks[:, :11].copy()
    observed[1, 10, 2] = bad
    with pytest.raises(ParameterError) as info:
        predictor.horizon(10, observed)
    assert info.value.name == "observed"


def test_horizon_beyond_the_network_refused() -> None:
    with pytest.raises(ParameterError) as info:
        LstmPredictor(11)
    assert info.value.name == "horizon"


def test_missing_weights_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.pt"
    with pytest.raises(WeightsFileError, match=r"absent\.pt: no such file") as info:
        LstmPredictor(3, path)
    assert info.value.path == path


@pytest.mark.parametrize("damage", ["garbage", "truncated", "other_dict", "nan_weight"])
def test_corrupt_weights_file(tmp_path: Path, damage: str) -> None:
    path = tmp_path / "bad.pt"
    if damage == "garbage":
        path.write_bytes(b"not a torch file at all")
    elif damage == "truncated":
        path.write_bytes(DEFAULT_WEIGHTS.read_bytes()[:5000])
    else:
        content = torch.load(DEFAULT_WEIGHTS, weights_only=True)
        if damage == "other_dict":
            content = {"weights": content["state_dict"]}
        else:
            content["state_dict"]["dense.weight"][0, 0] = float("nan")
        torch.save(content, path)
    with pytest.raises(WeightsFileError, match=r"bad\.pt") as info:
        LstmPredictor(3, path)
    assert isinstance(info.value, ParameterError)


def test_train_writes_a_loadable_file(tmp_path: Path) -> None:
    out = tmp_path / "w.pt"
    lines: list[str] = []
    report = train(out, 3, n_walks=6, n_points=60, epochs=1, log=lines.append)
    assert report.path == out
    assert any("epoch 1/1" in line for line in lines)
    predictor = LstmPredictor(8, out)
    assert predictor.window == 20
    assert np.isfinite(predictor.horizon(5, np.zeros((2, 6, 6)))).all()


def test_shipped_weights_are_small() -> None:
    assert DEFAULT_WEIGHTS.stat().st_size < 1_000_000


def test_synthetic_walks_seeded_and_plausible() -> None:
    a = synthetic_walks(SEED, 3, 300)
    np.testing.assert_array_equal(a.realized, synthetic_walks(SEED, 3, 300).realized)
    other = synthetic_walks(SEED, 3, 300, HELD_OUT_STREAM)
    assert not np.allclose(a.nominal, other.nominal)
    assert TRAIN_STREAM != HELD_OUT_STREAM
    step = np.diff(a.nominal, axis=1)
    speed = np.linalg.norm(step[..., :2], axis=-1) / 0.1
    assert speed.max() <= SPEED_RANGE_MPS[1] + 1e-9
    assert np.all(speed[:, 0] < 0.01)  # from rest
    # the handle's yaw follows the walking direction once walking
    moving = speed > 0.05
    direction = np.arctan2(step[..., 1], step[..., 0])
    midpoint_yaw = 0.5 * (a.nominal[:, 1:, 5] + a.nominal[:, :-1, 5])
    gap = np.mod(direction - midpoint_yaw + np.pi, 2 * np.pi) - np.pi
    # to a few hundredths: at 0.6 m/s a 120° turn within 0.2 m turns 0.6 rad in a step, and
    # the step's chord and its midpoint yaw part by that much
    assert np.abs(gap[moving]).max() < 0.05
    assert np.all((a.q >= 0.0) & (a.q <= 0.8))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_subcommands(p.add_subparsers(dest="command", required=True))
    return p


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["lstm-train", "--out", "x.pt", "--seed", "-1"], "--seed"),
        (["lstm-train", "--out", "x.pt", "--epochs", "0"], "--epochs"),
        (["lstm-eval", "--seed", "-2"], "--seed"),
        (["lstm-eval", "--trials", "0"], "--trials"),
        (["lstm-eval", "--weights", "/nonexistent/w.pt"], "--weights"),
    ],
)
def test_subcommands_name_the_bad_option(argv: list[str], name: str) -> None:
    args = parser().parse_args(argv)
    with pytest.raises(ParameterError) as info:
        args.func(args)
    assert info.value.name == name


def test_eval_subcommand_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    out = tmp_path / "lstm.json"
    args = parser().parse_args(
        ["lstm-eval", "--seed", "1", "--json", str(out), "--walks", "3", "--trials", "1"]
    )
    assert args.func(args) == 0
    figures = json.loads(out.read_text())
    assert {"lstm_rmse", "const_velocity_rmse", "inference_us"} <= set(figures)
    assert figures["lstm_rmse"] < figures["const_velocity_rmse"]
    assert "A+B" in capsys.readouterr().out
