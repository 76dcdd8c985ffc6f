"""Horizon sources that predict r̃ from the observed poses: the LSTM and a baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cotransport.checks import FloatArray, positive_int
from cotransport.errors import ParameterError
from cotransport.extras import requires_extra
from cotransport.numerics.prediction.defaults import DEFAULT_WEIGHTS
from cotransport.numerics.prediction.network import (
    FusedLstm,
    history_features,
    horizon_poses,
    load_network,
)

with requires_extra("predictor", "LSTM predictor"):
    import torch


def padded_history(observed: FloatArray, window: int) -> FloatArray:
    """The last ``window`` poses of ``observed`` (trials, n, 6), with the first pose
    repeated in front when n < window (the team starts at rest): (trials, window, 6)."""
    n = observed.shape[1]
    if n >= window:
        return observed[:, n - window :]
    pad = np.repeat(observed[:, :1], window - n, axis=1)
    return np.concatenate([pad, observed], axis=1)


def sliding_histories(realized: FloatArray, window: int, steps: FloatArray) -> FloatArray:
    """Histories (n·len(steps), window, 6) of walks (n, T, 6) at ``steps``, padded at the
    start as :meth:`LstmPredictor.horizon` pads them."""
    pad = np.repeat(realized[:, :1], window - 1, axis=1)
    padded = np.concatenate([pad, realized], axis=1)
    windows = np.lib.stride_tricks.sliding_window_view(padded, window, axis=1)
    return np.moveaxis(windows[:, steps], -1, -2).reshape(-1, window, 6)


def checked_observed(step: int, observed: FloatArray, window: int) -> FloatArray:
    """The padded history (trials, window, 6) float64 of a HorizonSource call's arguments.

    Raises:
        ParameterError: ``step`` not an integer >= 0; ``observed`` not a numeric
            (trials, step+1, 6) array, or a non-finite entry among the rows read (the
            last ``window`` and the first).
    """
    step = positive_int(step, "step", minimum=0)
    try:
        array = np.asarray(observed)
    except ValueError as exc:  # ragged nested sequences
        raise ParameterError("observed", "an array", type(observed).__name__) from exc
    if (
        array.ndim != 3
        or array.shape[0] < 1
        or array.shape[1:] != (step + 1, 6)
        or array.dtype.kind not in "fiu"
    ):
        raise ParameterError(
            "observed", f"a numeric array of shape (trials, {step + 1}, 6)", array.shape
        )
    history = padded_history(array.astype(np.float64, copy=False), window)
    if not np.isfinite(history).all():
        raise ParameterError("observed", "finite values", "NaN or inf")
    return history


class LstmPredictor:
    """The LSTM's prediction of r(step..step+H), a
    :class:`~cotransport.numerics.closed_loop.HorizonSource`.

    Every call predicts all trials in one batched pass of the network, in float64; the
    result depends on the last ``window`` observations only, so it is the same whatever was
    called before, and whatever batch a trial is in to within 1e-15 (:class:`FusedLstm`).

    Args:
        horizon: H, the number of predicted steps (1 to the network's ``max_horizon``).
        weights: Weights file (:func:`~.network.save_weights`); the shipped one by default.
        window: Historic poses fed to the network (τ = 0.1 s apart), a multiple of the
            network's block; the one it was trained with by default (another length runs,
            but out of the training conditions).

    Raises:
        WeightsFileError: Missing or invalid weights file.
        ParameterError: ``horizon`` or ``window`` out of range.
    """

    def __init__(
        self, horizon: int, weights: Path = DEFAULT_WEIGHTS, window: int | None = None
    ) -> None:
        network = load_network(weights)
        self.weights = Path(weights)
        self.max_horizon = network.max_horizon
        self.horizon_steps = positive_int(horizon, "horizon")
        if self.horizon_steps > self.max_horizon:
            raise ParameterError(
                "horizon", f"an integer <= {self.max_horizon}, the network's", horizon
            )
        self.window = network.window if window is None else positive_int(window, "window")
        if self.window % network.block:
            raise ParameterError("window", f"a multiple of {network.block}", window)
        self.network = network
        self._fused = FusedLstm(network)

    def predict_from_history(self, history: FloatArray) -> FloatArray:
        """(batch, H+1, 6): history[:, -1], then the H predicted poses, from histories
        (batch, window, 6) of world poses, oldest first (not validated)."""
        features = torch.from_numpy(history_features(history, np.float64))
        # The products are far too small to share among threads: with torch's default of
        # one thread per core a call was 8-20 times slower on a 2-core machine.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                out = self._fused(features).numpy()  # (batch, 4·max_horizon)
        finally:
            torch.set_num_threads(threads)
        displacements = out.reshape(len(out), self.max_horizon, 4)[:, : self.horizon_steps]
        return horizon_poses(history[:, -1], displacements)

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        """r(step..step+H) expected from ``observed`` = r(0..step).

        Args:
            step: The current step (>= 0).
            observed: (trials, step+1, 6) realized reference poses, world frame
                [x, y, z (m), roll, pitch, yaw (rad)]; only the last ``window`` rows (and
                the first, while step < window) are read.

        Returns:
            (trials, H+1, 6): observed[:, -1], then the H predicted poses.

        Raises:
            ParameterError: See :func:`checked_observed`.
        """
        return self.predict_from_history(checked_observed(step, observed, self.window))


class ConstantVelocity:
    """Baseline horizon source: positions extrapolated at the mean velocity of the last
    ``n_velocity`` steps, orientation held.

    Args:
        horizon: H, the number of predicted steps.
        n_velocity: Steps the velocity is averaged over (histories padded at the start
            like the LSTM's). The default, 1.5 s, has the lowest RMSE of 1-20 steps on
            held-out synthetic walks for H = 3 and H = 8: the disturbance is a random walk,
            so a short window turns its increments into velocity noise.
    """

    def __init__(self, horizon: int, n_velocity: int = 15) -> None:
        self.horizon_steps = positive_int(horizon, "horizon")
        self.n_velocity = positive_int(n_velocity, "n_velocity")

    def predict_from_history(self, history: FloatArray) -> FloatArray:
        """(batch, H+1, 6) from histories (batch, > n_velocity, 6), like the LSTM's."""
        current = history[:, -1]
        velocity = (current[:, :3] - history[:, -1 - self.n_velocity, :3]) / self.n_velocity
        out = np.repeat(current[:, None], self.horizon_steps + 1, axis=1)
        steps = np.arange(self.horizon_steps + 1, dtype=np.float64)
        out[..., :3] += steps[None, :, None] * velocity[:, None, :]
        return out

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        """Like :meth:`LstmPredictor.horizon`."""
        return self.predict_from_history(checked_observed(step, observed, self.n_velocity + 1))
