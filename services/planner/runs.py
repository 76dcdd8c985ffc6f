"""One run through the distributed stack: set up sim and predictor, plan every step.

The loop is driven by arrivals: for step t it waits for the robot's state, the human
observation and the predictor's horizon of step t, runs Algorithm 1 (candidates scored on
the pose-worker pool), publishes the command and a step record. The same library code and
seeded draws as the in-process engine give the same C_total (tests/stack).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import zenoh

from cotransport.errors import CotransportError
from cotransport.numerics.closed_loop import transition_costs
from cotransport.numerics.human import candidate_noise
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import (
    Planner,
    Scorer,
    Variant,
)
from cotransport.runtime.zenoh_config import control_publisher
from cotransport.spec import RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.planner.runs")


class RunError(CotransportError):
    """A run could not go on (a service did not answer, a message never came)."""


@dataclass(frozen=True)
class TrialRun:
    """One trial of one of a run's algorithms, on one robot namespace."""

    spec: RunSpec
    variant: Variant
    trial: int
    robot: str
    run_id: str

    def setup_message(self) -> dict[str, Any]:
        """The ``run_setup`` the robot side and the predictor get: the whole specification."""
        return {
            "robot": self.robot,
            "run_id": self.run_id,
            "trial": self.trial,
            "spec": self.spec.model_dump(mode="json"),
        }


def trial_run(
    robot: str, variant: str = "PO-HU", trial: int = 0, run_id: str | None = None, **spec: Any
) -> TrialRun:
    """One trial of a run of one algorithm; ``spec`` holds the other RunSpec fields."""
    return TrialRun(
        RunSpec(algorithms=[variant], trials=trial + 1, **spec),
        Variant.parse(variant),
        trial,
        robot,
        run_id or uuid.uuid4().hex,
    )


class RunResult(NamedTuple):
    """C_total of the run (and its terms), and how every step was planned."""

    cost_total: float
    tracking: float
    input: float
    pose: float
    steps: int
    deadline_misses: int
    records: list[dict[str, Any]]

    def summary(self) -> dict[str, Any]:
        return {
            "cost_total": self.cost_total,
            "tracking": self.tracking,
            "input": self.input,
            "pose": self.pose,
            "steps": self.steps,
        }


class Mailbox:
    """The messages of one run by (kind, step); the run waits on what it needs next."""

    KINDS: ClassVar[dict[str, str]] = {
        "state": "robot_state",
        "human": "human_observation",
        "horizon": "reference_horizon",
    }

    def __init__(self, session: zenoh.Session, contract: Contract, robot: str, run_id: str) -> None:
        self.contract = contract
        self.robot = robot
        self.run_id = run_id
        self._messages: dict[tuple[str, int], dict[str, Any]] = {}
        self._consumed: dict[str, int] = dict.fromkeys(self.KINDS, -1)
        self._ready = threading.Condition()
        key_of = {"state": keys.state, "human": keys.human, "horizon": keys.horizon}
        self._subscribers = [
            session.declare_subscriber(key_of[name](robot), self._handler(name))
            for name in self.KINDS
        ]

    def _handler(self, name: str) -> Any:
        kind = self.KINDS[name]

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = self.contract.decode(kind, sample.payload.to_bytes())
                if message["robot"] != self.robot:
                    raise BadMessage(kind, "robot", "does not match the key")
            except BadMessage as exc:
                log.warning("%s (rejected so far: %d)", exc, self.contract.rejected[kind])
                return
            if message["run_id"] != self.run_id:
                return  # another run on this robot (an earlier one finishing)
            with self._ready:
                if message["step"] > self._consumed[name]:  # late duplicates are dropped
                    self._messages[(name, message["step"])] = message
                    self._ready.notify_all()

        return on_sample

    def wait(
        self,
        name: str,
        step: int,
        timeout_s: float,
        nudge: Callable[[], None] | None = None,
        nudge_after_s: float = 0.5,
    ) -> dict[str, Any]:
        """The ``name`` message of ``step``; calls ``nudge`` every ``nudge_after_s`` while
        it is missing (a message lost to a network fault is asked for again)."""
        end = time.monotonic() + timeout_s
        next_nudge = time.monotonic() + nudge_after_s
        with self._ready:
            while (name, step) not in self._messages:
                now = time.monotonic()
                if now >= end:
                    raise RunError(f"no {name} message for step {step} within {timeout_s} s")
                if nudge is not None and now >= next_nudge:
                    nudge()
                    next_nudge = now + nudge_after_s
                self._ready.wait(min(end, next_nudge) - now)
            self._consumed[name] = step
            return self._messages.pop((name, step))

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def _setup(
    session: zenoh.Session, contract: Contract, key: str, run: TrialRun, timeout_s: float
) -> dict[str, Any]:
    """Get on a setup queryable until a service answers (it may still be starting); the
    service must act on exactly the run's specification."""
    setup = contract.encode("run_setup", run.setup_message())
    end = time.monotonic() + timeout_s
    while True:
        for reply in session.get(key, payload=setup, timeout=min(2.0, timeout_s)):
            if reply.ok is not None:
                answer = contract.decode("setup_reply", reply.ok.payload.to_bytes())
                if not answer["ok"]:
                    raise RunError(f"{key}: {answer.get('error', 'refused')}")
                if answer.get("spec_sha256") != run.spec.digest():
                    raise RunError(f"{key}: {answer['service']} acts on another specification")
                return answer
        if time.monotonic() > end:
            raise RunError(f"{key}: no service answered within {timeout_s} s")
        time.sleep(0.1)


def execute_run(
    session: zenoh.Session,
    contract: Contract,
    run: TrialRun,
    scorer: Scorer,
    kinematics: FetchKinematics,
    *,
    message_timeout_s: float = 10.0,
    setup_timeout_s: float = 30.0,
    cancel: threading.Event | None = None,
    sources: Any = None,
) -> RunResult:
    """Run one trial through the stack and return its costs and step records.

    Args:
        sources: Optional callable returning the last step's candidate sources (the pool's
            ``last_sources``), stored in the step records.

    Raises:
        RunError: A service refused the setup or a message did not arrive in time.
    """
    spec = run.spec
    config = spec.planner_config(run.variant)
    planner = Planner(kinematics, config, scorer)
    weights = config.weights
    mailbox = Mailbox(session, contract, run.robot, run.run_id)
    commands = control_publisher(session, keys.command(run.robot))
    events = session.declare_publisher(
        keys.events(run.robot),
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA_LOW,
    )
    head = {"robot": run.robot, "run_id": run.run_id}

    def event(kind: str, **fields: Any) -> None:
        message = {**head, "kind": kind, "stamp_ns": time.time_ns(), **fields}
        events.put(contract.encode("run_event", message))

    try:
        _setup(session, contract, keys.predictor_setup(run.robot), run, setup_timeout_s)
        answer = _setup(session, contract, keys.robot_setup(run.robot), run, setup_timeout_s)
        n_points = int(answer["n_points"])
        noise = candidate_noise(spec.seed, run.trial, n_points, spec.candidates)[None]
        event("started")
        last_command: bytes | None = None

        def resend_previous() -> None:
            """The robot answers a repeated command with its current state again."""
            if last_command is not None:
                commands.put(last_command)

        totals = np.zeros(3)
        records: list[dict[str, Any]] = []
        misses = 0
        state = mailbox.wait("state", 0, message_timeout_s)
        for t in range(n_points - 1):
            if cancel is not None and cancel.is_set():
                event("cancelled", step=t)
                raise RunError("cancelled")
            horizon = np.asarray(
                mailbox.wait("horizon", t, message_timeout_s, resend_previous)["poses"]
            )
            started = time.perf_counter()
            base_xy = np.asarray([state["base_xy"]], dtype=np.float64)
            theta = np.asarray([state["theta"]], dtype=np.float64)
            plan = planner.plan(base_xy, theta, horizon[None], noise[:, t], t)
            command = {**head, "step": t, "stamp_ns": time.time_ns(), "u": plan.u[0].tolist()}
            payload = contract.encode("command", command)
            commands.put(payload)
            plan_us = (time.perf_counter() - started) * 1e6
            met = plan_us < config.dt_s * 1e6
            misses += not met
            record = {
                "u": plan.u[0].tolist(),
                "theta_bar": plan.theta_bar[0].tolist(),
                "best": int(plan.best[0]),
                "cost": float(plan.costs[0, plan.best[0]]),
                "plan_us": plan_us,
                "sources": sources()
                if sources is not None
                else {"local": list(range(plan.candidates.shape[1]))},
                "deadline_met": met,
            }
            records.append(record)
            event("step", step=t, record=record)
            last_command = payload
            state = mailbox.wait("state", t + 1, message_timeout_s, resend_previous)
            human = mailbox.wait("human", t + 1, message_timeout_s, resend_previous)
            parts = transition_costs(
                weights,
                np.asarray([state["ee_pose"]]),
                np.asarray([human["pose"]]),
                np.asarray([state["u_executed"]]),
                plan.theta_bar,
                theta,
            )
            totals += [float(p[0]) for p in parts]
        outcome = RunResult(
            cost_total=float(totals.sum()),
            tracking=float(totals[0]),
            input=float(totals[1]),
            pose=float(totals[2]),
            steps=n_points - 1,
            deadline_misses=misses,
            records=records,
        )
        event("finished", result=outcome.summary())
        return outcome
    except CotransportError as exc:
        if not isinstance(exc, RunError) or str(exc) != "cancelled":
            event("failed", error=str(exc)[:2000])
        raise
    finally:
        mailbox.close()
        commands.undeclare()
        events.undeclare()
