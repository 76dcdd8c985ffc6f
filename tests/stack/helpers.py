"""Helpers of the service tests: a planner session of the test's own, the in-process reference."""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any, NamedTuple

import numpy as np
import zenoh

from cotransport.apps.experiments import run_trials
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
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
    **fields: Any,
) -> TrialOutcome:
    """One trial through the stack, as a batch of one lane."""
    spec, lane = trial_spec(**fields)
    result = run_batch(
        session, contract, spec, [lane], robot, run_id or uuid.uuid4().hex, pool, KIN,
        message_timeout_s=30.0, setup_timeout_s=60.0, cancel=cancel,
    )  # fmt: skip
    return outcome(result)


class Planner:
    """The test's own planner process side: a session, a pool, runs."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        # the tests exercise the workers: even one robot's step goes to them
        self.pool = WorkerPool(self.session, self.contract, KIN, local_choice=False)

    def run(
        self, robot: str = "fetch0", cancel: threading.Event | None = None, **spec: Any
    ) -> TrialOutcome:
        return one_trial(self.session, self.contract, self.pool, robot, cancel=cancel, **spec)

    def close(self) -> None:
        self.pool.close()
        self.session.close()


def in_process_cost(fields: dict[str, Any]) -> float:
    """C_total of the same trial by the in-process engine."""
    spec, lane = trial_spec(**fields)
    return float(run_trials(spec, lane.variant, [lane.trial], kinematics=KIN).cost_total[0])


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
