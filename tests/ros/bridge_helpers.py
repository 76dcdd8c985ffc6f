"""The test side of the bridge's wire: a Zenoh session that sets up runs, sends commands and
e-stops, records every state and human observation, and runs the planner."""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any, NamedTuple

import numpy as np
import zenoh

from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.spec import RunSpec
from cotransport.wire import auth, keys
from cotransport.wire.messages import Contract, now_us
from stack.helpers import TrialOutcome, one_trial

ROBOT = "fetch0"
BRIDGE_MODULE = "cotransport.services.fetch_bridge"
KIN = FetchKinematics()


class Tracking(NamedTuple):
    """How well the EE followed the human's handle over a run (position only)."""

    rms_m: float
    max_m: float
    final_m: float
    base_travel_m: float  # distance from the base's start to its end


class Wire:
    """The test's own Zenoh session on the robot's keys."""

    def __init__(self, endpoint: str, robot: str = ROBOT) -> None:
        self.robot = robot
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        self._ready = threading.Condition()
        self.states: dict[tuple[str, int], dict[str, Any]] = {}
        self.humans: dict[tuple[str, int], dict[str, Any]] = {}
        self.state_arrivals: list[tuple[float, str, int]] = []  # (time.time(), run, step)
        self.run_keys: dict[str, bytes] = {}
        self._subscribers = [
            self.session.declare_subscriber(keys.state(robot), self._keep("robot_state")),
            self.session.declare_subscriber(keys.human(robot), self._keep("human_observation")),
        ]
        self._commands = zenoh_config.control_publisher(self.session, keys.command(robot))
        self._estop = zenoh_config.control_publisher(self.session, keys.estop(robot))

    def _keep(self, kind: str) -> Any:
        store = self.states if kind == "robot_state" else self.humans

        def on_sample(sample: zenoh.Sample) -> None:
            message = self.contract.decode_frame(kind, sample.payload.to_bytes()).lane(0)
            with self._ready:
                store[(message["run_id"], message["step"])] = message
                if kind == "robot_state":
                    self.state_arrivals.append((time.time(), message["run_id"], message["step"]))
                self._ready.notify_all()

        return on_sample

    def setup(self, timeout_s: float = 60.0, **fields: Any) -> tuple[str, dict[str, Any]]:
        """Set up a run (asking until the robot side answers); its id and the reply."""
        run_id = uuid.uuid4().hex
        setup = setup_message(self.robot, run_id, n_points=50, **fields)
        payload = self.contract.encode("run_setup", setup)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for reply in self.session.get(keys.robot_setup(self.robot), payload=payload, timeout=2):
                if reply.ok is not None:
                    answer = self.contract.decode("setup_reply", reply.ok.payload.to_bytes())
                    if answer["ok"]:  # the planner's key: it signs the run's commands
                        self.run_keys[run_id] = bytes.fromhex(answer["run_key"])
                    return run_id, answer
            time.sleep(0.2)
        raise AssertionError(f"no robot side answered the setup within {timeout_s} s")

    def command(self, run_id: str, step: int, u: list[float]) -> float:
        """Send a command; returns the time it was sent (Unix seconds)."""
        sent = time.time()
        payload = command_frame(self.contract, self.robot, run_id, step, u)
        self._commands.put(payload, attachment=auth.sign(self.run_keys[run_id], payload))
        return sent

    def raw_command(self, payload: bytes) -> None:
        self._commands.put(payload)

    def estop(self, engaged: bool, stamp_ns: int | None = None, reason: str = "test") -> float:
        """Engage or release the e-stop; returns the time it was sent (Unix seconds)."""
        message = {
            "robot": self.robot,
            "engaged": engaged,
            "stamp_us": (time.time_ns() if stamp_ns is None else stamp_ns) // 1000,
            "reason": reason,
        }
        sent = time.time()
        self._estop.put(self.contract.encode("estop", message))
        return sent

    def wait_state(self, run_id: str, step: int, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """State ``step`` of the run, or None if it did not come within ``timeout_s``."""
        end = time.monotonic() + timeout_s
        with self._ready:
            while (run_id, step) not in self.states:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._ready.wait(left)
            return self.states[(run_id, step)]

    def tracking(self, run_id: str, n_points: int) -> Tracking:
        """EE position error against the human's handle over steps 1 .. T-1."""
        last = (run_id, n_points - 1)
        with self._ready:
            # The planner's own subscriber may have seen the last step before ours did.
            self._ready.wait_for(lambda: last in self.states and last in self.humans, 5.0)
            ee = np.array([self.states[(run_id, t)]["ee_pose"][:3] for t in range(n_points)])
            hand = np.array([self.humans[(run_id, t)]["pose"][:3] for t in range(n_points)])
            base = np.array([self.states[(run_id, t)]["base_xy"] for t in (0, n_points - 1)])
        error = np.linalg.norm(ee - hand, axis=1)[1:]
        return Tracking(
            rms_m=float(np.sqrt(np.mean(error**2))),
            max_m=float(error.max()),
            final_m=float(error[-1]),
            base_travel_m=float(np.linalg.norm(base[1] - base[0])),
        )

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._commands.undeclare()
        self._estop.undeclare()
        self.session.close()


def command_frame(
    contract: Contract, robot: str, run_id: str, step: int, u: list[float] | Any, **extra: Any
) -> bytes:
    """A one-lane ``command`` frame (``extra``: more header fields, ``final``)."""
    head = {"robot": robot, "run_id": run_id, "step": step, "stamp_us": now_us(), "lanes": 1}
    head |= extra
    return contract.encode_frame("command", head, [("u", np.array([u], dtype=np.float64))])


def setup_message(robot: str, run_id: str, trial: int = 0, **spec: Any) -> dict[str, Any]:
    """A ``run_setup`` of one lane: the default RunSpec with ``spec``'s fields (not validated
    here, so a test can send what the robot side must refuse)."""
    return {
        "robot": robot,
        "run_id": run_id,
        "trials": [trial],
        "spec": {**RunSpec().model_dump(mode="json"), **spec},
    }


class PlannerClient(Wire):
    """A :class:`Wire` that also plans: a pose-worker pool and one-lane batches."""

    def __init__(self, endpoint: str, robot: str = ROBOT) -> None:
        super().__init__(endpoint, robot)
        self.pool = WorkerPool(self.session, self.contract, KIN, local_choice=False)

    def run(self, **spec: Any) -> tuple[str, TrialOutcome]:
        run_id = uuid.uuid4().hex
        return run_id, one_trial(self.session, self.contract, self.pool, self.robot, run_id, **spec)

    def close(self) -> None:
        self.pool.close()
        super().close()
