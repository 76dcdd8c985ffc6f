"""Helpers of the service tests: a planner session of the test's own, the in-process reference."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import zenoh

from cotransport.apps.experiments import run_trials
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Plan, Variant
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec
from cotransport.wire.messages import Contract

KIN = FetchKinematics()


class TrialOutcome(NamedTuple):
    """One lane of a batch: its costs and how each of its steps was planned."""

    cost_total: float
    steps: int
    deadline_misses: int
    records: list[dict[str, Any]]  # per step: sources (who scored how many), deadline_met, u

    def summary(self) -> dict[str, Any]:
        return {"cost_total": self.cost_total, "steps": self.steps}


def outcome(result: ClosedLoopResult, lane: int = 0) -> TrialOutcome:
    met = ~result.late(DT_S)
    records = [
        {"sources": sources, "deadline_met": bool(ok), "plan_us": float(s * 1e6), "u": u.tolist()}
        for sources, ok, s, u in zip(
            result.sources, met, result.plan_seconds, result.commands[lane], strict=True
        )
    ]
    return TrialOutcome(float(result.cost_total[lane]), len(records), int(np.sum(~met)), records)


def trial_spec(variant: str = "PO-HU", trial: int = 0, **spec: Any) -> tuple[RunSpec, Lane]:
    """A one-algorithm run of the given fields, and the lane of one of its trials."""
    return RunSpec(algorithms=[variant], trials=trial + 1, **spec), Lane(
        Variant.parse(variant), trial
    )


def one_trial(
    session: zenoh.Session,
    contract: Contract,
    pool: WorkerPool,
    robot: str,
    run_id: str | None = None,
    cancel: threading.Event | None = None,
    on_step: Callable[[int, list[Plan]], None] | None = None,
    **fields: Any,
) -> TrialOutcome:
    """One trial through the stack, as a batch of one lane (``on_step`` as run_batch's)."""
    spec, lane = trial_spec(**fields)
    result = run_batch(
        session, contract, spec, [lane], robot, run_id or uuid.uuid4().hex, pool, KIN,
        message_timeout_s=30.0, setup_timeout_s=60.0, cancel=cancel, on_step=on_step,
    )  # fmt: skip
    return outcome(result)


#: Pool deadlines for the tests that assert where the work went: no share is late, however
#: loaded the machine. (A late share is scored in the planner, which is right, and changes
#: no number; but these tests look at the workers.)
PATIENT: dict[str, Any] = {"deadline_s": 30.0, "max_deadline_s": 30.0}


class Planner:
    """The test's own planner process side: a session, a pool, runs.

    Args:
        endpoint: The stack's router.
        patient: Wait for every share's reply (:data:`PATIENT`), instead of scoring a late
            one here.
    """

    def __init__(self, endpoint: str, patient: bool = False) -> None:
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        # the tests exercise the workers: even one robot's step goes to them
        self.pool = WorkerPool(
            self.session, self.contract, KIN, local_choice=False, **(PATIENT if patient else {})
        )

    def run(
        self,
        robot: str = "fetch0",
        cancel: threading.Event | None = None,
        on_step: Callable[[int, list[Plan]], None] | None = None,
        **spec: Any,
    ) -> TrialOutcome:
        return one_trial(
            self.session, self.contract, self.pool, robot, cancel=cancel, on_step=on_step, **spec
        )

    def close(self) -> None:
        self.pool.close()
        self.session.close()


class Background(threading.Thread):
    """``call(**kwargs)`` in a thread of its own; after :meth:`join`, its ``result`` or the
    ``error`` it raised."""

    def __init__(self, call: Callable[..., Any], **kwargs: Any) -> None:
        super().__init__(daemon=True)
        self.call, self.kwargs = call, kwargs
        self.result: Any = None
        self.error: BaseException | None = None
        self.start()

    def run(self) -> None:
        try:
            self.result = self.call(**self.kwargs)
        except BaseException as exc:  # handed to the test, which asserts on it
            self.error = exc


class Hold:
    """An ``on_step`` hook that keeps a run live for as long as a test needs it, however fast
    the machine: from step ``at`` on, each step waits up to ``each_s`` for :meth:`release`
    (well inside the 5 s after which the services count a silent run as abandoned), so the
    run cannot end before the test lets it."""

    def __init__(self, at: int = 3, each_s: float = 1.0) -> None:
        self.at, self.each_s = at, each_s
        self.step = -1  # the last step planned
        self.reached = threading.Event()  # the run is at step ``at``, held
        self._released = threading.Event()

    def __call__(self, step: int, plans: list[Plan]) -> None:
        self.step = step
        if step >= self.at:
            self.reached.set()
            self._released.wait(self.each_s)

    def release(self) -> None:
        self._released.set()


def in_process_totals(fields: dict[str, Any]) -> dict[str, float]:
    """C_total, its terms and the failures (ClosedLoopResult.totals) of the same trial by
    the in-process engine."""
    spec, lane = trial_spec(**fields)
    return run_trials(spec, lane.variant, [lane.trial], kinematics=KIN).totals(0)


def in_process_cost(fields: dict[str, Any]) -> float:
    """C_total of the same trial by the in-process engine."""
    return in_process_totals(fields)["cost_total"]


def wait_until(predicate: object, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


def rotation_quaternion(q: dict[str, float]) -> np.ndarray:
    """The rotation matrix (3, 3) of a unit quaternion, written out."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def chain_to_world(link: str, transforms: list[dict[str, Any]]) -> np.ndarray:
    """``link``'s frame (4, 4) in ``world``, composing foxglove.FrameTransforms (as Foxglove's
    3D panel does) from the link up to the root."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    frame = np.eye(4)
    while link != "world":
        t = by_child[link]
        step = np.eye(4)
        step[:3, :3] = rotation_quaternion(t["rotation"])
        step[:3, 3] = [t["translation"][axis] for axis in "xyz"]
        frame = step @ frame
        link = t["parent_frame_id"]
    return frame
