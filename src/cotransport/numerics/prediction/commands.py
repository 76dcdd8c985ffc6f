"""The ``lstm-train`` and ``lstm-eval`` subcommands, for the ``cotransport`` command.

Registering them imports no torch (every ``cotransport`` call parses this); the commands
import the network when they run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cotransport.checks import positive_int
from cotransport.numerics.prediction.defaults import (
    DEFAULT_WEIGHTS,
    EVAL_TRIALS,
    EVAL_WALKS,
    TRAIN_EPOCHS,
    TRAIN_WALKS,
)


def cmd_lstm_train(args: argparse.Namespace) -> int:
    """Train the predictor on synthetic walks and write its weights file."""
    from cotransport.numerics.prediction.training import train

    train(
        Path(args.out),
        positive_int(args.seed, "--seed", minimum=0),
        n_walks=positive_int(args.walks, "--walks"),
        epochs=positive_int(args.epochs, "--epochs"),
    )
    return 0


def cmd_lstm_eval(args: argparse.Namespace) -> int:
    """Print the predictor's RMSE beside the constant-velocity baseline, and its latency."""
    from cotransport.numerics.prediction.evaluation import evaluate
    from cotransport.numerics.prediction.network import WeightsFileError

    seed = positive_int(args.seed, "--seed", minimum=0)
    n_walks = positive_int(args.walks, "--walks")
    n_trials = positive_int(args.trials, "--trials")
    weights = Path(args.weights)
    if not weights.is_file():
        raise WeightsFileError(weights, "no such file", name="--weights")
    evaluate(
        weights,
        seed,
        Path(args.json) if args.json else None,
        n_walks=n_walks,
        n_trials=n_trials,
    )
    return 0


def add_subcommands(subparsers: Any) -> None:
    """Register ``lstm-train`` and ``lstm-eval`` on an argparse sub-parser collection.

    Args:
        subparsers: What ``ArgumentParser.add_subparsers()`` returned. Each command sets
            ``func`` (returns the exit status) and raises a
            :class:`~cotransport.errors.ParameterError` naming the bad option.
    """
    train_parser = subparsers.add_parser(
        "lstm-train", help="train the LSTM human-pose predictor on synthetic walks"
    )
    train_parser.add_argument("--out", required=True, help="weights file to write (.pt)")
    train_parser.add_argument("--seed", type=int, default=0)
    train_parser.add_argument("--walks", type=int, default=TRAIN_WALKS, help="training walks")
    train_parser.add_argument("--epochs", type=int, default=TRAIN_EPOCHS)
    train_parser.set_defaults(func=cmd_lstm_train)

    eval_parser = subparsers.add_parser(
        "lstm-eval", help="LSTM predictor against constant velocity: RMSE and latency"
    )
    eval_parser.add_argument(
        "--weights", default=str(DEFAULT_WEIGHTS), help="weights file (default: shipped)"
    )
    eval_parser.add_argument("--seed", type=int, default=0)
    eval_parser.add_argument("--json", help="also write the figures to this file")
    eval_parser.add_argument(
        "--walks", type=int, default=EVAL_WALKS, help="held-out synthetic walks"
    )
    eval_parser.add_argument(
        "--trials",
        type=int,
        default=EVAL_TRIALS,
        help="disturbance draws per trajectory and q",
    )
    eval_parser.set_defaults(func=cmd_lstm_eval)
