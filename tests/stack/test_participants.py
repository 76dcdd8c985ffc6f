"""Only a run's own participants speak in it (schemas/keys.md, "Who speaks"): an intruder on
the bus that knows the live run (its id and step are in every state frame) publishes
well-formed frames of its own on every control key, and setups for the same robot.

Each attack runs beside a real run through the stack (router, sim, predictor, two
workers); what the intruder sent is counted, and what must hold is checked: the run's
C_total equals the in-process one, or, where the intruder can only be detected, the run
stops naming it.
"""

from __future__ import annotations

import queue
import re
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import pytest
import zenoh

from cotransport.apps.stack import Stack
from cotransport.numerics.planning import Plan
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import zenoh_config
from cotransport.runtime.remote import RunError, run_batch, wire_run_id
from cotransport.spec import RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract, load_schemas, now_us

from .helpers import KIN, Hold, Planner, in_process_cost, trial_spec

ROBOT = "fetch0"
SPEC: dict[str, Any] = {"trajectory": "B", "variant": "PO-HU", "trial": 2, "n_points": 120}
#: The intruder stops after this many frames of each attack (bounded load).
MAX_FRAMES = 2000
#: The stamp of the intruder's frames: it knows its own when they come back to it.
OWN_STAMP = 1


class Intruder:
    """A session of its own that watches the run's states and, for each, calls ``act``
    (in a thread of its own: never inside a Zenoh callback)."""

    def __init__(self, endpoint: str, act: Callable[[Intruder, dict[str, Any]], None]) -> None:
        self.contract = Contract()
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.sent = 0
        self.act = act
        self.publishers = {
            name: self.session.declare_publisher(
                key(ROBOT), congestion_control=zenoh.CongestionControl.DROP
            )
            for name, key in (
                ("state", keys.state),
                ("human", keys.human),
                ("horizon", keys.horizon),
                ("command", keys.command),
            )
        }
        self._seen: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()
        self._subscriber = self.session.declare_subscriber(keys.state(ROBOT), self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        header = self.contract.decode_frame("robot_state", sample.payload.to_bytes()).header
        if header["stamp_us"] != OWN_STAMP:  # not one of its own
            self._seen.put(header)

    def _work(self) -> None:
        while (header := self._seen.get()) is not None:
            if self.sent < MAX_FRAMES:
                self.act(self, header)

    def publish(self, name: str, kind: str, header: dict[str, Any], arrays: Any) -> None:
        """A well-formed frame, with a made-up signature (or none)."""
        payload = self.contract.encode_frame(kind, {**header, "stamp_us": OWN_STAMP}, arrays)
        tag = secrets.token_bytes(16) if self.sent % 2 else None
        self.publishers[name].put(payload, attachment=tag)
        self.sent += 1

    def close(self) -> None:
        self._subscriber.undeclare()
        self._seen.put(None)
        self._thread.join(10)
        self.session.close()


def head(state: dict[str, Any], step: int) -> dict[str, Any]:
    return {
        "robot": ROBOT,
        "run_id": state["run_id"],
        "step": step,
        "stamp_us": now_us(),
        "lanes": state["lanes"],
    }


def full_speed_commands(intruder: Intruder, state: dict[str, Any]) -> None:
    u = np.full((state["lanes"], 9), 10.0)
    for _ in range(3):  # before the planner's, for the step the sim is at
        intruder.publish("command", "command", head(state, state["step"]), [("u", u)])


def states_ahead(intruder: Intruder, state: dict[str, Any]) -> None:
    lanes = state["lanes"]
    arrays = [
        ("base_xy", np.full((lanes, 2), 5.0)),
        ("theta", np.zeros((lanes, 8))),
        ("ee_pose", np.zeros((lanes, 6))),
        ("u_executed", np.zeros((lanes, 9))),
    ]
    for ahead in (1, 2):  # the coming steps, before the sim's own
        intruder.publish("state", "robot_state", head(state, state["step"] + ahead), arrays)


def horizons_ahead(intruder: Intruder, state: dict[str, Any]) -> None:
    poses = np.ones((state["lanes"], 9, 6))
    for ahead in (0, 1):
        header = {**head(state, state["step"] + ahead), "horizon": 8, "observed_tag": ""}
        intruder.publish("horizon", "reference_horizon", header, [("poses", poses)])


def with_intruder(
    stack: Stack, planner: Planner, act: Callable[[Intruder, dict[str, Any]], None]
) -> tuple[Any, int]:
    """The run's outcome (or its RunError) with the intruder at work, and what it sent."""
    intruder = Intruder(stack.endpoint, act)
    try:
        time.sleep(0.5)  # its subscription reaches the router
        try:
            return planner.run(robot=ROBOT, **SPEC), intruder.sent
        except RunError as exc:
            return exc, intruder.sent
    finally:
        intruder.close()


@pytest.mark.parametrize(
    "act", [full_speed_commands, states_ahead, horizons_ahead], ids=lambda f: f.__name__
)
def test_frames_not_signed_by_the_run_change_nothing(
    stack: Stack, planner: Planner, act: Callable[[Intruder, dict[str, Any]], None]
) -> None:
    refused_before = sum(planner.contract.rejected.values())
    result, sent = with_intruder(stack, planner, act)
    assert not isinstance(result, Exception), result
    assert sent >= 100
    expected = in_process_cost(SPEC)
    assert abs(result.cost_total - expected) <= 1e-9 * expected  # the run never noticed
    if act is not full_speed_commands:  # the planner refused them (the sim, the commands)
        assert sum(planner.contract.rejected.values()) - refused_before >= sent // 2


def test_a_human_observation_from_elsewhere_costs_a_round_trip(
    stack: Stack, planner: Planner
) -> None:
    """Someone publishing the human's handle ahead of the robot side feeds the predictor:
    the planner sees that the horizon comes from an observation the robot side did not
    sign, drops it, and names the robot side's to the predictor, which computes the
    horizon from that one (schemas/keys.md): the run ends as the in-process one does."""

    def humans_ahead(intruder: Intruder, state: dict[str, Any]) -> None:
        if state["step"] >= 20:
            pose = np.full((state["lanes"], 6), 0.3)
            header = head(state, state["step"] + 1)
            intruder.publish("human", "human_observation", header, [("pose", pose)])

    result, sent = with_intruder(stack, planner, humans_ahead)
    assert sent >= 50
    assert not isinstance(result, Exception), result
    expected = in_process_cost(SPEC)
    assert abs(result.cost_total - expected) <= 1e-9 * expected


def test_setups_from_elsewhere_are_answered_busy(stack: Stack, planner: Planner) -> None:
    """Valid setups for the robot of a live run, on both setup keys, from another session:
    each is answered busy and the run goes on with the same numbers. The run is held at
    step 3 until every setup has been answered, so it is live for all of them."""
    outcome: dict[str, Any] = {}
    hold = Hold(at=3)
    runner = threading.Thread(
        target=lambda: outcome.update(r=planner.run(robot=ROBOT, on_step=hold, **SPEC))
    )
    answers: list[dict[str, Any]] = []
    contract = Contract()
    other = RunSpec(trajectory="A", n_points=30)
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        runner.start()
        try:
            assert hold.reached.wait(60), "the run never reached step 3"
            message = {"robot": ROBOT, "run_id": "takeover", "trials": [0],
                       "spec": other.model_dump(mode="json")}  # fmt: skip
            payload = contract.encode("run_setup", message)
            for _ in range(10):
                for key in (keys.robot_setup(ROBOT), keys.predictor_setup(ROBOT)):
                    for reply in session.get(key, payload=payload, timeout=5.0):
                        assert reply.ok is not None
                        answers.append(contract.decode("setup_reply", reply.ok.payload.to_bytes()))
            assert runner.is_alive()  # held: every answer came while the run was live
        finally:
            hold.release()
            runner.join(120)
    assert len(answers) == 20
    assert all(a["ok"] is False and a["busy"] is True for a in answers), answers
    assert all("run_key" not in a for a in answers)
    expected = in_process_cost(SPEC)
    assert abs(outcome["r"].cost_total - expected) <= 1e-9 * expected


def test_the_next_run_starts_at_once_after_the_planner_ends_one(
    stack: Stack, planner: Planner
) -> None:
    """A run ended early (cancelled, failed) frees its robot through the signed final
    command: the next setups are not answered busy, as they would be for the 5 s after
    which an abandoned run is freed."""
    cancel = threading.Event()

    def cancel_at_step_3(step: int, plans: list[Plan]) -> None:
        if step == 3:
            cancel.set()  # the run ends at this step, however fast the machine

    with pytest.raises(RunError, match="cancelled"):
        planner.run(robot=ROBOT, cancel=cancel, on_step=cancel_at_step_3, **SPEC)
    contract = Contract()
    spec = RunSpec(algorithms=["PO-HU"], trajectory="A", n_points=30)
    message = {"robot": ROBOT, "run_id": "next", "trials": [0]}
    payload = contract.encode("run_setup", {**message, "spec": spec.model_dump(mode="json")})
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        for key in (keys.predictor_setup(ROBOT), keys.robot_setup(ROBOT)):
            (reply,) = list(session.get(key, payload=payload, timeout=30.0))
            assert reply.ok is not None
            answer = contract.decode("setup_reply", reply.ok.payload.to_bytes())
            assert answer["ok"] is True, (key, answer)  # not busy: the robot was freed at once


def test_observations_from_elsewhere_do_not_hold_an_abandoned_run(stack: Stack) -> None:
    """A run whose planner went away is free for a new setup after 5 s, whatever human
    observations someone publishes to the predictor meanwhile (repeated or new steps: only
    commands signed by the run's planner keep it live)."""
    contract = Contract()
    spec = RunSpec(trajectory="A", n_points=30, reference="predicted").model_dump(mode="json")

    def setup(session: zenoh.Session, run_id: str) -> dict[str, Any]:
        payload = contract.encode(
            "run_setup", {"robot": ROBOT, "run_id": run_id, "trials": [0], "spec": spec}
        )
        (reply,) = list(session.get(keys.predictor_setup(ROBOT), payload=payload, timeout=30.0))
        assert reply.ok is not None
        return contract.decode("setup_reply", reply.ok.payload.to_bytes())

    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        assert setup(session, "abandoned")["ok"]
        header = {"robot": ROBOT, "run_id": "abandoned", "lanes": 1}
        repeats = 0
        end = time.monotonic() + 6.5  # past ABANDONED_AFTER_S
        while time.monotonic() < end:
            frame = contract.encode_frame(
                "human_observation",
                {**header, "step": repeats // 2, "stamp_us": now_us()},  # each twice
                [("pose", np.zeros((1, 6)))],
            )  # fmt: skip
            session.put(keys.human(ROBOT), frame)
            repeats += 1
            time.sleep(0.1)
        answer = setup(session, "next")
    print(f"{repeats} observations of steps 0 to {repeats // 2}; then {answer}")
    assert answer["ok"], answer


class SetupSpy:
    """A queryable of its own on the predictor's setup key: it sees each setup of the
    robot (its run id, answering nothing), and at once puts ``count`` unsigned frames of
    each of ``names`` for step 0 (from a thread of its own, not Zenoh's callback)."""

    ARRAYS: ClassVar[dict[str, tuple[str, list[tuple[str, int]]]]] = {
        "state": ("robot_state", [("base_xy", 2), ("theta", 8), ("ee_pose", 6), ("u_executed", 9)]),
        "human": ("human_observation", [("pose", 6)]),
    }

    def __init__(self, endpoint: str, names: tuple[str, ...], count: int) -> None:
        self.contract = Contract()
        self.names, self.count, self.sent = names, count, 0
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self._setups: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._flood, daemon=True)
        self._thread.start()
        self._queryable = self.session.declare_queryable(keys.predictor_setup(ROBOT), self._spy)

    def _spy(self, query: zenoh.Query) -> None:
        with query:  # finalized, no reply: the planner does not wait for it
            if query.payload is not None:
                self._setups.put(self.contract.decode("run_setup", query.payload.to_bytes()))

    def _flood(self) -> None:
        while (setup := self._setups.get()) is not None:
            lanes = len(setup["trials"])
            head = {"robot": ROBOT, "run_id": setup["run_id"], "step": 0, "lanes": lanes}
            for _ in range(self.count):
                for name in self.names:
                    kind, layout = self.ARRAYS[name]
                    arrays = [(a, np.full((lanes, width), 0.1)) for a, width in layout]
                    frame = self.contract.encode_frame(kind, {**head, "stamp_us": now_us()}, arrays)
                    self.session.put(
                        keys.state(ROBOT) if name == "state" else keys.human(ROBOT), frame
                    )
                    self.sent += 1

    def close(self) -> None:
        self._queryable.undeclare()
        self._setups.put(None)
        self._thread.join(10)
        self.session.close()


def test_unsigned_frames_of_step_0_do_not_crowd_out_the_robot_sides(
    stack: Stack, planner: Planner
) -> None:
    """Whoever sees the setup (a queryable on the predictor's key) knows the run id before
    the robot side answers, and puts unsigned state-0 and human-0 frames first: the robot
    side's signed ones are kept, or asked for again (a command of step −1), the predictor
    is told which observation is the robot side's, and the run ends as the in-process one
    does."""
    spy = SetupSpy(stack.endpoint, ("state", "human"), count=50)
    try:
        time.sleep(0.5)  # its queryable reaches the router
        result = planner.run(robot=ROBOT, **{**SPEC, "n_points": 30})
    finally:
        spy.close()
    assert spy.sent == 2 * 50
    expected = in_process_cost({**SPEC, "n_points": 30})
    assert abs(result.cost_total - expected) <= 1e-9 * expected


def test_batch_run_ids_cannot_be_guessed() -> None:
    """An experiment's batches and a run's trials go on the wire under ids with 64 random
    bits after their readable parts: knowing the experiment's id (GET /experiments) does
    not give a batch's before its setup is sent."""
    pattern = re.compile(load_schemas()["command"]["properties"]["run_id"]["pattern"])
    ids = {wire_run_id("0123456789abcdef", "slalom_P_Q1000_q0.4", 100) for _ in range(1000)}
    assert len(ids) == 1000
    for run_id in ids:
        assert run_id.startswith("0123456789abcdef.slalom_P_Q1000_q0.4.100.")
        assert pattern.fullmatch(run_id)


def test_a_period_the_robot_ran_without_a_command_is_a_deadline_miss(
    stack: Stack, planner: Planner
) -> None:
    """A realtime run whose planner is held for 0.15 s after step 5 (as a burst on its
    session would hold it): the robot side runs the next period with u = 0 and says so in
    its state, and that step is a deadline miss though its planning took no time at all."""
    spec, lane = trial_spec(**{**SPEC, "n_points": 30, "clock": "realtime"})

    def hold(step: int, plans: list[Plan]) -> None:
        if step == 5:
            time.sleep(0.15)  # longer than a period: the robot's next one has no command

    result = run_batch(
        planner.session, planner.contract, spec, [lane], ROBOT, wire_run_id("held"),
        planner.pool, KIN, message_timeout_s=30.0, on_step=hold,
    )  # fmt: skip
    assert result.periods_missed is not None
    print(
        f"periods missed: {np.flatnonzero(result.periods_missed).tolist()}; step 6 planned in "
        f"{result.plan_seconds[6] * 1e3:.1f} ms (the old count, planning over τ, missed it)"
    )
    assert result.periods_missed[6]  # the period after the held step
    assert result.late(DT_S)[6]
    assert result.deadline_misses(DT_S) >= int(result.periods_missed.sum()) >= 1
