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
from cotransport.numerics.closed_loop import HorizonSource
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.setup import ABANDONED_AFTER_S, RobotBusyError, RunSetup, answer_setup
from cotransport.runtime.zenoh_config import Publishers
from cotransport.wire import auth, keys
from cotransport.wire.messages import BadMessage, Contract, now_us

log = logging.getLogger("cotransport.predictor")

SERVICE = "predictor"


@dataclass
class PredictorRun:
    """One run's horizon source and what has been observed of its lanes."""

    setup: RunSetup
    source: HorizonSource
    observed: FloatArray  # (lanes, T, 6) the observations so far, in their rows
    steps: int = 0  # observations received
    key: bytes = field(default_factory=auth.new_key)  # signs its horizons
    tags: dict[int, bytes] = field(default_factory=dict)  # the observations' tags, by step
    named: dict[int, bytes] = field(default_factory=dict)  # tags its planner named, by step
    heard_at: float = field(default_factory=time.monotonic)  # its planner's last command

    def busy(self) -> str | None:
        """Why another run may not replace this one now (None: it may)."""
        silent_s = time.monotonic() - self.heard_at
        if self.steps >= self.observed.shape[1] or silent_s > ABANDONED_AFTER_S:
            return None
        return f"robot {self.setup.robot} is in run {self.setup.run_id} ({silent_s:.1f} s ago)"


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
            session.declare_subscriber(keys.command("*"), self._on_command),
        ]

    def close(self) -> None:
        log.info("predictor: %s", self.contract.summary())
        for entity in self._entities:
            entity.undeclare()
        self._publish.close()

    def _on_setup(self, query: zenoh.Query) -> None:
        answer_setup(query, self.contract, SERVICE, keys.predictor_setup, self._start)

    def _start(self, setup: RunSetup) -> dict[str, Any]:
        with self._lock:
            live = self.runs.get(setup.robot)
            busy = live.busy() if live is not None else None
            if busy is not None:
                raise RobotBusyError(busy)
            for robot in [r for r, run in self.runs.items() if run.busy() is None]:
                del self.runs[robot]  # ended or abandoned: memory is not kept for ever
        spec = setup.spec
        observed = np.zeros((len(setup.trials), spec.points(), 6))
        run = PredictorRun(setup, spec.horizon_source(self.kinematics), observed)
        with self._lock:
            self.runs[setup.robot] = run
        log.info(
            "robot %s: run %s, %d lane(s), %s horizon H = %d",
            setup.robot, setup.run_id, len(setup.trials), spec.reference, spec.horizon_steps,
        )  # fmt: skip
        return {"lanes": len(setup.trials), "run_key": run.key.hex()}

    def _on_command(self, sample: zenoh.Sample) -> None:
        """The planner's commands are signed for this predictor too: they alone keep its run
        live (observations are taken unsigned, so anyone could), and ``final`` ends it."""
        payload = sample.payload.to_bytes()
        try:
            head = self.contract.decode_frame("command", payload).header
        except BadMessage:
            return  # the robot side's to report: commands are its input
        run = self.runs.get(head["robot"])
        if (
            run is not None
            and head["run_id"] == run.setup.run_id
            and auth.signed_by(run.key, payload, auth.attachment_of(sample))
        ):
            run.heard_at = time.monotonic()
            if head.get("final"):
                run.steps = run.observed.shape[1]  # at its end: the robot may be set up again
            elif "observed_tag" in head:  # the robot side's observation of the next step
                step = head["step"] + 1
                run.named = {s: t for s, t in run.named.items() if s >= step - 1}
                run.named[step] = bytes.fromhex(head["observed_tag"])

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
            tag = auth.attachment_of(sample) or b""
            tag = tag if len(tag) == auth.TAG_BYTES else b""  # one tag, or none
            wanted = run.named.get(step)
            named = wanted is not None and tag == wanted
            if step >= run.observed.shape[1] or not (named or step in (run.steps, run.steps - 1)):
                raise BadMessage(kind, "step", f"expected {run.steps}")
            if step == run.steps and wanted is not None and not named:
                raise BadMessage(kind, "$", "not the observation its planner named")
        except BadMessage as exc:
            self.contract.report(log, exc)
            return
        if (named and run.tags.get(step) != tag) or step == run.steps:
            # The step's observation: the first one, or the one the planner named (which
            # replaces whatever came before it, and drops any taken after it).
            run.observed[:, step] = frame.arrays["pose"]
            run.tags = {s: t for s, t in run.tags.items() if step - 2 < s < step}
            run.tags[step] = tag
            run.steps = step + 1
        # else the sim sent the last observation again: its horizon was lost, send it again
        poses = run.source.horizon(step, run.observed[:, : step + 1])
        header = {**{k: head[k] for k in ("robot", "run_id", "step", "lanes")}}
        header |= {
            "stamp_us": now_us(),
            "horizon": poses.shape[1] - 1,
            "observed_tag": run.tags.get(step, b"").hex(),
        }
        payload = self.contract.encode_frame(
            "reference_horizon", header, [("poses", poses)], check=False
        )
        self._publish(keys.horizon(head["robot"]), payload, auth.sign(run.key, payload))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-predictor", description=__doc__)
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(zenoh_config.from_args(args), "predictor", Predictor)
