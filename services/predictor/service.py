"""Predictor service: for every human observation, the horizon the planner should track.

Set up per run by a get on ``cotransport/<robot>/predictor/setup``. Listens to
``cotransport/<robot>/human`` and publishes ``cotransport/<robot>/horizon`` for the same
step: in ``nominal`` mode the known trajectory r̃ shifted by the observed offset, in
``predicted`` mode the LSTM's prediction from the observed history
(:mod:`cotransport.numerics.prediction`).
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.closed_loop import HorizonSource, NominalHorizon
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.setup import RunSetup, answer_setup
from cotransport.runtime.zenoh_config import control_publisher
from cotransport.spec import Reference, RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.predictor")

SERVICE = "predictor"


def horizon_source(spec: RunSpec, kinematics: FetchKinematics) -> HorizonSource:
    """The run's horizon provider: nominal r̃, or the LSTM (loaded only when asked for)."""
    if spec.reference is Reference.PREDICTED:
        from cotransport.numerics.prediction import LstmPredictor

        return LstmPredictor(horizon=spec.horizon_steps)
    return NominalHorizon(spec.nominal(kinematics), spec.horizon_steps)


@dataclass
class PredictorRun:
    setup: RunSetup
    source: HorizonSource
    observed: list[FloatArray] = field(default_factory=list)


class Predictor:
    """Horizon streams of every robot this process serves."""

    def __init__(self, session: zenoh.Session, contract: Contract | None = None) -> None:
        self.session = session
        self.contract = contract or Contract()
        self.kinematics = FetchKinematics()
        self.runs: dict[str, PredictorRun] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self._entities: list[zenoh.Queryable[None] | zenoh.Subscriber[None]] = [
            session.declare_queryable(keys.predictor_setup("*"), self._on_setup),
            session.declare_subscriber(keys.human("*"), self._on_human),
        ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()

    def _on_setup(self, query: zenoh.Query) -> None:
        answer_setup(query, self.contract, SERVICE, keys.predictor_setup, self._start)

    def _start(self, setup: RunSetup) -> dict[str, Any]:
        robot = setup.robot
        run = PredictorRun(setup, horizon_source(setup.spec, self.kinematics))
        with self._lock:
            self.runs[robot] = run
            if robot not in self._publishers:
                self._publishers[robot] = control_publisher(self.session, keys.horizon(robot))
        log.info(
            "robot %s: run %s, %s horizon H = %d",
            robot, setup.run_id, setup.spec.reference, setup.spec.horizon_steps,
        )  # fmt: skip
        return {}

    def _on_human(self, sample: zenoh.Sample) -> None:
        try:
            message = self.contract.decode("human_observation", sample.payload.to_bytes())
            robot = message["robot"]
            if str(sample.key_expr) != keys.human(robot):
                raise BadMessage("human_observation", "robot", "does not match the key")
            run = self.runs.get(robot)
            if run is None or message["run_id"] != run.setup.run_id:
                raise BadMessage("human_observation", "run_id", "no such run on this robot")
            step = message["step"]
            if step not in (len(run.observed), len(run.observed) - 1):
                raise BadMessage("human_observation", "step", f"expected {len(run.observed)}")
        except BadMessage as exc:
            log.warning(
                "%s (rejected so far: %d)", exc, self.contract.rejected["human_observation"]
            )
            return
        if step == len(run.observed):
            run.observed.append(np.asarray(message["pose"], dtype=np.float64))
        # else the sim sent the last observation again: its horizon was lost, send it again
        history = np.asarray(run.observed[: step + 1])[None]  # (1, t+1, 6)
        poses = run.source.horizon(step, history)[0]
        out = {
            "robot": robot,
            "run_id": message["run_id"],
            "step": message["step"],
            "stamp_ns": time.time_ns(),
            "poses": poses.tolist(),
        }
        self._publishers[robot].put(self.contract.encode("reference_horizon", out))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-predictor", description=__doc__)
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(zenoh_config.from_args(args), "predictor", Predictor)
