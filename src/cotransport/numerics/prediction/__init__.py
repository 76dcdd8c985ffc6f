"""LSTM prediction of the human's future handle poses r̃ (paper, Experiments: A_P, B_P).

:class:`LstmPredictor` is a :class:`~cotransport.numerics.closed_loop.HorizonSource`: each control
step it maps the observed poses r(0..t) of all trials to r(t..t+H), H <= 10, with the
paper's network (2 × LSTM(50) + dense) fed the last 2 s of poses in the current heading
frame (:mod:`.network`). It is trained on seeded synthetic walks with the project's
disturbance model (:mod:`.synthetic`, :mod:`.training`) and the weights ship as
``assets/lstm_predictor.pt`` (seed 0, 1200 walks at 0.10-0.60 m/s, 6 epochs, 41k parameters,
170 kB; 1,033 s of training here).

Measured by ``cotransport lstm-eval --seed 0`` (:mod:`.evaluation`): position RMSE (m)
over the horizon against the realized future, 20 disturbance draws per case.

==================  =======  =============  ==========================
data, H             LSTM     const. vel.    floor (conditional mean)
==================  =======  =============  ==========================
synthetic, H = 3    0.0308   0.0413         0.0289
synthetic, H = 8    0.0555   0.0931         0.0434
A, q = 0.4, H = 3   0.0309   0.0407         0.0296
A, q = 0.4, H = 8   0.0528   0.0934         0.0446
A, q = 0.7, H = 3   0.0399   0.0508         0.0386
A, q = 0.7, H = 8   0.0657   0.1095         0.0579
B, q = 0.4, H = 3   0.0301   0.0366         0.0291
B, q = 0.4, H = 8   0.0475   0.0706         0.0434
B, q = 0.7, H = 3   0.0401   0.0481         0.0390
B, q = 0.7, H = 8   0.0628   0.0906         0.0584
==================  =======  =============  ==========================

Most of every figure is the floor: the disturbance increments still to come, which no
predictor can know. Above it (excess = sqrt(RMSE² − floor²)), A and B pooled, the LSTM
leaves 9.1 mm at H = 3 and 26 mm at H = 8, the constant-velocity extrapolation (velocity
over the last 5 steps, its best window) 28 mm and 76 mm. One call took a median 0.80 ms for
one trial and 2.5 ms for 100 trials batched, on one thread of a 2-core machine with other
jobs running (load 3-4).
"""

from typing import Any

from cotransport.numerics.prediction.commands import add_subcommands

__all__ = [
    "DEFAULT_WEIGHTS",
    "ConstantVelocity",
    "LstmPredictor",
    "WeightsFileError",
    "add_subcommands",
    "evaluate",
    "synthetic_walks",
    "train",
]

_LAZY = {  # torch is imported only when one of these is used
    "DEFAULT_WEIGHTS": "defaults",
    "WeightsFileError": "network",
    "ConstantVelocity": "predictor",
    "LstmPredictor": "predictor",
    "evaluate": "evaluation",
    "synthetic_walks": "synthetic",
    "train": "training",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
