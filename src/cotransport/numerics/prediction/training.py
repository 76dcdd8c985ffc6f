"""Training of the LSTM predictor on synthetic walks (:mod:`.synthetic`).

Samples are (history window, future) pairs cut from the realized walks r at every step t,
histories padded at the start as at inference (:func:`.predictor.padded_history`). The
target is the continuation of the *nominal* path from the current observation,
r(t) + r̃(t+k) − r̃(t), in the heading frame: the future disturbance increments are
zero-mean and independent of the past, so this is the conditional mean of r(t+k) and the
minimizer of the expected squared error; using it instead of the noisy realized future
gives the same optimum with far less label noise.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cotransport.checks import positive_int
from cotransport.extras import requires_extra
from cotransport.numerics.prediction.defaults import TRAIN_EPOCHS, TRAIN_WALKS
from cotransport.numerics.prediction.network import (
    LstmNetwork,
    heading_frame_targets,
    history_features,
    save_weights,
)
from cotransport.numerics.prediction.predictor import sliding_histories
from cotransport.numerics.prediction.synthetic import TRAIN_STREAM, Walks, synthetic_walks

with requires_extra("predictor", "LSTM predictor"):
    import torch

DEFAULT_WALKS = TRAIN_WALKS
DEFAULT_EPOCHS = TRAIN_EPOCHS
#: Validation walks during training: neither training nor held-out evaluation data.
VALIDATION_STREAM = 2


class TrainReport(NamedTuple):
    """What :func:`train` did."""

    path: Path
    seconds: float
    train_loss: float  # standardized MSE, last epoch
    validation_loss: float  # standardized MSE on the validation walks, final
    n_parameters: int


class Samples(NamedTuple):
    """Every (walk, step) pair of a set of walks, as network inputs and targets."""

    features: torch.Tensor  # (n, window, 4) float32
    targets: torch.Tensor  # (n, max_horizon, 4) float32, heading-frame displacements


def make_samples(walks: Walks, window: int, max_horizon: int, chunk: int = 64) -> Samples:
    """Cut every step t = 0..T−1−max_horizon of every walk into a sample."""
    n_walks, n_points = walks.realized.shape[:2]
    steps = np.arange(n_points - max_horizon)
    ahead = steps[:, None] + np.arange(1, max_horizon + 1)  # (steps, H)
    features, targets = [], []
    for part in range(0, n_walks, chunk):  # in chunks: histories are window times the walks
        realized = walks.realized[part : part + chunk]
        nominal = walks.nominal[part : part + chunk]
        features.append(history_features(sliding_histories(realized, window, steps)))
        # the conditional mean of r(t+k): the observation plus the nominal displacement
        now = realized[:, steps]
        future = now[:, :, None] + nominal[:, ahead] - nominal[:, steps, None]
        targets.append(heading_frame_targets(now, future).reshape(-1, max_horizon, 4))
    return Samples(
        torch.from_numpy(np.concatenate(features)),
        torch.from_numpy(np.concatenate(targets).astype(np.float32)),
    )


def _standardization(network: LstmNetwork, samples: Samples) -> None:
    features = samples.features.reshape(-1, network.input_mean.shape[0])
    targets = samples.targets.reshape(samples.targets.shape[0], -1)
    network.input_mean.copy_(features.mean(0))
    network.input_std.copy_(features.std(0).clamp_min(1e-6))
    network.output_mean.copy_(targets.mean(0))
    network.output_std.copy_(targets.std(0).clamp_min(1e-6))


def _loss(network: LstmNetwork, features: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    flat = targets.reshape(targets.shape[0], -1)
    standardized = (flat - network.output_mean) / network.output_std
    return torch.mean((network.standardized(features) - standardized) ** 2)


def train(
    out: Path,
    seed: int,
    *,
    n_walks: int = DEFAULT_WALKS,
    n_points: int = 400,
    window: int = 20,
    block: int = 10,
    max_horizon: int = 10,
    epochs: int = DEFAULT_EPOCHS,
    batch_size: int = 256,
    learning_rate: float = 3e-3,
    log: Callable[[str], None] = print,
) -> TrainReport:
    """Generate synthetic walks, train the network with Adam and save it to ``out``.

    Args:
        out: Weights file to write.
        seed: Seeds the walks, the initialization and the batch order (integer >= 0).
        n_walks: Training walks (a sixth as many more for validation).
        n_points: Samples per walk (τ = 0.1 s).
        window: History length fed to the network (steps, a multiple of ``block``).
        block: Consecutive poses per element of the LSTM's input sequence.
        max_horizon: Predicted steps (>= 8 so that the predictor serves H = 8).
        epochs: Passes over the training samples.
        batch_size: Samples per Adam step.
        learning_rate: Initial Adam step size, cosine-decayed to 3 % of it.
        log: Where progress lines go.

    Returns:
        Where the weights went, how long it took and the final losses.
    """
    seed = positive_int(seed, "seed", minimum=0)
    window = positive_int(window, "window", minimum=2)
    block = positive_int(block, "block")
    max_horizon = positive_int(max_horizon, "max_horizon")
    n_points = positive_int(n_points, "n_points", minimum=max_horizon + 2)
    epochs = positive_int(epochs, "epochs")
    batch_size = positive_int(batch_size, "batch_size")
    started = time.perf_counter()
    train_set = make_samples(
        synthetic_walks(seed, n_walks, n_points, TRAIN_STREAM), window, max_horizon
    )
    validation = make_samples(
        synthetic_walks(seed, max(n_walks // 6, 1), n_points, VALIDATION_STREAM),
        window,
        max_horizon,
    )
    log(
        f"{len(train_set.features)} training and {len(validation.features)} validation "
        f"samples in {time.perf_counter() - started:.1f} s"
    )
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)  # nn.LSTM initializes from the global generator
    network = LstmNetwork(window, block, max_horizon)
    _standardization(network, train_set)
    optimizer = torch.optim.Adam(network.parameters(), lr=learning_rate)
    n_batches = len(train_set.features) // batch_size
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimizer, T_max=epochs * n_batches, eta_min=0.03 * learning_rate
    )
    train_loss = validation_loss = float("nan")
    for epoch in range(epochs):
        network.train()
        order = torch.randperm(len(train_set.features), generator=generator)
        total = 0.0
        for b in range(n_batches):
            index = order[b * batch_size : (b + 1) * batch_size]
            loss = _loss(network, train_set.features[index], train_set.targets[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total += float(loss.detach())
        train_loss = total / n_batches
        validation_loss = _evaluate_loss(network, validation)
        log(
            f"epoch {epoch + 1}/{epochs}: loss (standardized MSE) train {train_loss:.4f}, "
            f"validation {validation_loss:.4f}, {time.perf_counter() - started:.0f} s elapsed"
        )
    network.eval()
    save_weights(network, Path(out))
    seconds = time.perf_counter() - started
    n_parameters = sum(p.numel() for p in network.parameters())
    log(f"wrote {out} ({n_parameters} parameters) after {seconds:.0f} s")
    return TrainReport(Path(out), seconds, train_loss, validation_loss, n_parameters)


def _evaluate_loss(network: LstmNetwork, samples: Samples, chunk: int = 8192) -> float:
    network.eval()
    total = 0.0
    with torch.inference_mode():
        for i in range(0, len(samples.features), chunk):
            part = slice(i, i + chunk)
            n = len(samples.features[part])
            total += float(_loss(network, samples.features[part], samples.targets[part])) * n
    return total / len(samples.features)
