"""The LSTM network that predicts the human's future poses, and its weights file.

Network (paper, Experiments): two stacked LSTM layers of 50 units and a dense output layer,
fed the sequence of historic poses. The last ``window`` = 20 poses (2 s) are fed as a
sequence of blocks of ``block`` = 10 consecutive poses: the recurrence is inherently
sequential, so its cost grows with the sequence length (one step of both layers for 100
trials costs 0.1-0.2 ms on one CPU core), while blocks keep every pose of the history.

Representation. The human's future in world coordinates depends on where the team stands
and which way it walks only through a translation and a rotation about the vertical, so the
network sees and predicts the motion in the frame of the current observation:

* inputs, per historic pose: its position relative to the current one, rotated into the
  current heading frame (forward, left, up; m), and its yaw relative to the current yaw,
  unwrapped (rad). The heading frame is the current yaw: the handle's yaw follows the
  walking direction (:mod:`cotransport.numerics.trajectories`) and, unlike the positions, carries
  no disturbance (D has no orientation part), so it is a clean heading even at rest;
* outputs: displacements from the current pose in the same frame (forward, left, up, yaw)
  for k = 1..max_horizon, rotated back to the world and added to the current observation;
* roll and pitch are held at their current values: the object is carried level and the
  disturbance does not reach them, so there is nothing to predict.

Inputs and outputs are standardized with constants stored in the weights file. For speed,
inference runs :class:`FusedLstm`, the same network with the standardization folded into
the first and last layers, in float64 (equal to the module within float32 rounding).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cotransport.checks import FloatArray, positive_int
from cotransport.errors import ParameterError
from cotransport.extras import requires_extra

with requires_extra("predictor", "LSTM predictor"):
    import torch
    from torch import nn

WEIGHTS_FORMAT = "cotransport.lstm_predictor/1"
HIDDEN = 50
LAYERS = 2
N_FEATURES = 4  # per pose: forward, left, up (m), yaw (rad), relative to the current pose
N_TARGETS = 4  # per predicted step: the same quantities


class WeightsFileError(ParameterError):
    """A predictor weights file is missing, unreadable or holds something unexpected.

    Attributes:
        path: The file.
        reason: What is wrong with it.
    """

    def __init__(self, path: Path, reason: str, name: str = "weights") -> None:
        self.path = path
        self.reason = reason
        super().__init__(name, "an LSTM predictor weights file", f"{path}: {reason}")


class LstmNetwork(nn.Module):
    """2 × LSTM(50) + dense, with the standardization of inputs and outputs as buffers.

    Args:
        window: Historic poses fed (a multiple of ``block``).
        block: Consecutive poses per element of the LSTM's input sequence.
        max_horizon: Predicted steps.
    """

    input_mean: torch.Tensor
    input_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(self, window: int, block: int, max_horizon: int) -> None:
        super().__init__()
        if window % block:
            raise ParameterError("window", f"a multiple of block = {block}", window)
        self.window = window
        self.block = block
        self.max_horizon = max_horizon
        n_inputs = N_FEATURES * block
        self.lstm = nn.LSTM(n_inputs, HIDDEN, num_layers=LAYERS, batch_first=True)
        self.dense = nn.Linear(HIDDEN, N_TARGETS * max_horizon)
        self.register_buffer("input_mean", torch.zeros(n_inputs))
        self.register_buffer("input_std", torch.ones(n_inputs))
        self.register_buffer("output_mean", torch.zeros(N_TARGETS * max_horizon))
        self.register_buffer("output_std", torch.ones(N_TARGETS * max_horizon))

    def standardized(self, features: torch.Tensor) -> torch.Tensor:
        """Standardized outputs (batch, 4·max_horizon) from features (batch, window, 4)."""
        blocks = features.reshape(features.shape[0], -1, N_FEATURES * self.block)
        hidden, _ = self.lstm((blocks - self.input_mean) / self.input_std)
        return self.dense(hidden[:, -1])

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Displacements (batch, 4·max_horizon) in the heading frame: for k = 1..max_horizon
        forward, left, up (m) and yaw (rad)."""
        return self.output_mean + self.output_std * self.standardized(features)


class FusedLstm:
    """:class:`LstmNetwork`'s forward pass with fewer, larger tensor operations.

    The input standardization is folded into the first layer's input weights and the output
    one into the dense layer; the g gate is computed as tanh(x) = 2σ(2x) − 1 so that one
    sigmoid serves all four gates; the zero initial state skips the first recurrent
    products; layer 2 multiplies [input, state] by its stacked weights at once.

    It computes in float64: a matrix product's rounding depends on how many rows it has, and
    in float32 a trial's forecast moved by 1e-7 with the size of its batch. In float64 such
    differences stay near 1e-16, so a trial predicted alone (a single robot through the
    services) and in a batch of hundreds (an experiment) gives the same C_total to 1e-12.
    """

    def __init__(self, network: LstmNetwork) -> None:
        w = dict(network.lstm.named_parameters())  # weight_ih_l0, bias_hh_l1, ...
        n = HIDDEN
        with torch.no_grad():
            gate_scale = torch.ones(4 * n, 1)
            gate_scale[2 * n : 3 * n] = 2.0  # gate order i, f, g, o
            w_in = w["weight_ih_l0"] / network.input_std
            b1 = w["bias_ih_l0"] + w["bias_hh_l0"] - w_in @ network.input_mean
            self.w1_in = (gate_scale * w_in).T.contiguous()  # (4·block, 200)
            self.b1 = (gate_scale[:, 0] * b1).contiguous()
            self.w1_rec = (gate_scale * w["weight_hh_l0"]).T.contiguous()  # (50, 200)
            w2 = torch.cat([w["weight_ih_l1"], w["weight_hh_l1"]], dim=1)
            self.w2 = (gate_scale * w2).T.contiguous()  # (100, 200)
            self.w2_in = self.w2[:n].contiguous()
            self.b2 = (gate_scale[:, 0] * (w["bias_ih_l1"] + w["bias_hh_l1"])).contiguous()
            self.w_out = (network.output_std[:, None] * network.dense.weight).T.contiguous()
            self.b_out = (network.output_std * network.dense.bias + network.output_mean).clone()
        self.n_inputs = N_FEATURES * network.block
        for name in ("w1_in", "b1", "w1_rec", "w2", "w2_in", "b2", "w_out", "b_out"):
            setattr(self, name, getattr(self, name).double())

    @staticmethod
    def _cell(gates: torch.Tensor, c: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        s = torch.sigmoid(gates)
        n = HIDDEN
        i, f, g_half, o = s[:, :n], s[:, n : 2 * n], s[:, 2 * n : 3 * n], s[:, 3 * n :]
        # c' = f c + i g with g = 2 g_half − 1
        base = -i if c is None else f * c - i
        c = torch.addcmul(base, i, g_half, value=2.0)
        return o * torch.tanh(c), c

    def __call__(self, features: torch.Tensor) -> torch.Tensor:
        """Like :meth:`LstmNetwork.forward`; call under ``torch.inference_mode``."""
        batch = features.shape[0]
        steps = features.shape[1] * features.shape[2] // self.n_inputs
        flat = features.reshape(batch * steps, self.n_inputs)
        projected = torch.addmm(self.b1, flat, self.w1_in).view(batch, steps, 4 * HIDDEN)
        h1, c1 = self._cell(projected[:, 0], None)
        h2, c2 = self._cell(torch.addmm(self.b2, h1, self.w2_in), None)
        for t in range(1, steps):
            h1, c1 = self._cell(torch.addmm(projected[:, t], h1, self.w1_rec), c1)
            h2, c2 = self._cell(torch.addmm(self.b2, torch.cat([h1, h2], dim=1), self.w2), c2)
        return torch.addmm(self.b_out, h2, self.w_out)


def history_features(history: FloatArray, dtype: type = np.float32) -> FloatArray:
    """Network inputs (batch, window, 4) from poses (batch, window, 6), current last; float32
    for training, float64 for inference (:class:`FusedLstm`).

    Positions relative to the current one in its heading frame (forward, left, up; m) and
    yaw relative to the current yaw, unwrapped along the window (rad).
    """
    now = history[:, -1:]  # (batch, 1, 6)
    cos, sin = np.cos(now[..., 5]), np.sin(now[..., 5])  # (batch, 1)
    dx = history[..., 0] - now[..., 0]  # (batch, window)
    dy = history[..., 1] - now[..., 1]
    features = np.empty((*history.shape[:2], N_FEATURES), dtype=dtype)
    features[..., 0] = cos * dx + sin * dy
    features[..., 1] = cos * dy - sin * dx
    features[..., 2] = history[..., 2] - now[..., 2]
    relative_yaw = history[..., 5] - now[..., 5]
    # Exact for a continuous yaw sequence; a jump of 2π (yaw wrapped to (−π, π] by the
    # source) shows as |relative yaw| > π unless the window turns through π, so unwrap then.
    if np.abs(relative_yaw).max() > np.pi:
        yaw = np.unwrap(history[..., 5], axis=1)
        relative_yaw = yaw - yaw[:, -1:]
    features[..., 3] = relative_yaw
    return features


def heading_frame_targets(current: FloatArray, future: FloatArray) -> FloatArray:
    """Displacements (..., H, 4) of ``future`` (..., H, 6) from ``current`` (..., 6) in the
    heading frame of ``current``: what the network is trained to output."""
    yaw_now = current[..., None, 5]
    cos, sin = np.cos(yaw_now), np.sin(yaw_now)
    d = future[..., :3] - current[..., None, :3]
    targets = np.empty((*future.shape[:-1], N_TARGETS))
    targets[..., 0] = cos * d[..., 0] + sin * d[..., 1]
    targets[..., 1] = cos * d[..., 1] - sin * d[..., 0]
    targets[..., 2] = d[..., 2]
    yaw = np.unwrap(np.concatenate([yaw_now, future[..., 5]], axis=-1), axis=-1)
    targets[..., 3] = yaw[..., 1:] - yaw[..., :1]
    return targets


def horizon_poses(current: FloatArray, displacements: FloatArray) -> FloatArray:
    """(batch, H+1, 6): ``current`` (batch, 6) world poses, then the poses displaced from
    them by the heading-frame ``displacements`` (batch, H, 4); roll and pitch held."""
    yaw_now = current[:, None, 5]
    cos, sin = np.cos(yaw_now), np.sin(yaw_now)
    out = np.repeat(current[:, None], displacements.shape[1] + 1, axis=1)
    forward, left = displacements[..., 0], displacements[..., 1]
    ahead = out[:, 1:]
    ahead[..., 0] += cos * forward - sin * left
    ahead[..., 1] += sin * forward + cos * left
    ahead[..., 2] += displacements[..., 2]
    ahead[..., 5] += displacements[..., 3]
    return out


def save_weights(network: LstmNetwork, path: Path) -> None:
    """Write the network, its standardization and its configuration to one file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": WEIGHTS_FORMAT,
            "window": network.window,
            "block": network.block,
            "max_horizon": network.max_horizon,
            "hidden": HIDDEN,
            "layers": LAYERS,
            "n_features": N_FEATURES,
            "state_dict": {k: v.detach().clone() for k, v in network.state_dict().items()},
        },
        path,
    )


def load_network(path: Path) -> LstmNetwork:
    """Read a weights file written by :func:`save_weights` and check what it holds.

    Raises:
        WeightsFileError: Missing or unreadable file, another format or configuration,
            missing or misshapen tensors, non-finite values or a non-positive scale.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsFileError(path, "no such file")
    try:
        content: Any = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a damaged archive surfaces as many exception types
        raise WeightsFileError(path, f"not a readable torch file ({exc})") from exc
    if not isinstance(content, dict) or content.get("format") != WEIGHTS_FORMAT:
        raise WeightsFileError(path, f"not in the format {WEIGHTS_FORMAT!r}")
    fixed = {"hidden": HIDDEN, "layers": LAYERS, "n_features": N_FEATURES}
    for key, value in fixed.items():
        if content.get(key) != value:
            raise WeightsFileError(path, f"{key} = {content.get(key)!r}, expected {value}")
    try:
        network = LstmNetwork(
            positive_int(content.get("window"), "window"),
            positive_int(content.get("block"), "block"),
            positive_int(content.get("max_horizon"), "max_horizon"),
        )
    except ParameterError as exc:
        raise WeightsFileError(path, str(exc)) from exc
    state = content.get("state_dict")
    if not isinstance(state, dict) or not all(
        isinstance(v, torch.Tensor) and v.is_floating_point() and bool(torch.isfinite(v).all())
        for v in state.values()
    ):
        raise WeightsFileError(path, "state_dict is not a dict of finite float tensors")
    try:
        network.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise WeightsFileError(path, f"tensors do not fit the network ({exc})") from exc
    if not bool((network.input_std > 0).all() and (network.output_std > 0).all()):
        raise WeightsFileError(path, "a standardization scale is not positive")
    return network.eval()
