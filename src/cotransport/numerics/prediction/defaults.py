"""Defaults of the predictor shared by the commands and the torch modules (no torch here)."""

from importlib.resources import files
from pathlib import Path

#: The shipped weights (seed 0).
DEFAULT_WEIGHTS = Path(str(files("cotransport") / "assets" / "lstm_predictor.pt"))
#: Training: synthetic walks and epochs.
TRAIN_WALKS = 1200
TRAIN_EPOCHS = 6
#: Evaluation: held-out synthetic walks, disturbance draws per trajectory and q.
EVAL_WALKS = 200
EVAL_TRIALS = 20
