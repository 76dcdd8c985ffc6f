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
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.closed_loop import HorizonSource, NominalHorizon
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.setup import RunSetup, answer_setup
from cotransport.runtime.zenoh_config import Publishers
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
    """One run's horizon source and what has been observed of its lanes."""

    setup: RunSetup
    source: HorizonSource
    observed: FloatArray  # (lanes, T, 6) the observations so far, in their rows
    steps: int = 0  # observations received


class Predictor:
    """Horizon streams of every robot this process serves: one frame per observation frame,
    every lane's horizon from one batched call."""

    def __init__(self, session: zenoh.Session, contract: Contract | None = None) -> None:
        self.session = session
        self.contract = contract or Contract()
        self.kinematics = FetchKinematics()
        self.runs: dict[str, PredictorRun] = {}
        self._publish = Publishers(session)
        self._lock = threading.Lock()
        self._entities: list[zenoh.Queryable[None] | zenoh.Subscriber[None]] = [
            session.declare_queryable(keys.predictor_setup("*"), self._on_setup),
            session.declare_subscriber(keys.human("*"), self._on_human),
        ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self._publish.close()

    def _on_setup(self, query: zenoh.Query) -> None:
        answer_setup(query, self.contract, SERVICE, keys.predictor_setup, self._start)

    def _start(self, setup: RunSetup) -> dict[str, Any]:
        spec = setup.spec
        observed = np.zeros((len(setup.trials), spec.points(), 6))
        run = PredictorRun(setup, horizon_source(spec, self.kinematics), observed)
        with self._lock:
            self.runs[setup.robot] = run
        log.info(
            "robot %s: run %s, %d lane(s), %s horizon H = %d",
            setup.robot, setup.run_id, len(setup.trials), spec.reference, spec.horizon_steps,
        )  # fmt: skip
        return {"lanes": len(setup.trials)}

    def _on_human(self, sample: zenoh.Sample) -> None:
        kind = "human_observation"
        try:
            frame = self.contract.decode_frame(kind, sample.payload.to_bytes())
            head = frame.header
            if str(sample.key_expr) != keys.human(head["robot"]):
                raise BadMessage(kind, "robot", "does not match the key")
            run = self.runs.get(head["robot"])
            if run is None or head["run_id"] != run.setup.run_id:
                raise BadMessage(kind, "run_id", "no such run on this robot")
            step, lanes = head["step"], len(run.observed)
            if head["lanes"] != lanes:
                raise BadMessage(kind, "lanes", f"the run has {lanes}")
            if step not in (run.steps, run.steps - 1) or step >= run.observed.shape[1]:
                raise BadMessage(kind, "step", f"expected {run.steps}")
        except BadMessage as exc:
            log.warning("%s (rejected so far: %d)", exc, self.contract.rejected[kind])
            return
        if step == run.steps:
            run.observed[:, step] = frame.arrays["pose"]
            run.steps += 1
        # else the sim sent the last observation again: its horizon was lost, send it again
        poses = run.source.horizon(step, run.observed[:, : step + 1])
        header = {**{k: head[k] for k in ("robot", "run_id", "step", "lanes")}}
        header |= {"stamp_ns": time.time_ns(), "horizon": poses.shape[1] - 1}
        payload = self.contract.encode_frame(
            "reference_horizon", header, [("poses", poses)], check=False
        )
        self._publish(keys.horizon(head["robot"]), payload)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-predictor", description=__doc__)
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(zenoh_config.from_args(args), "predictor", Predictor)
