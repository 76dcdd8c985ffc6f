"""The planner's half of the protocol: a run's robots and human through the services.

:class:`RemoteWorld` is a :class:`~cotransport.numerics.closed_loop.World`: it sets the run
up on the predictor and on the robot side (sim or Fetch bridge), and each step publishes
the command frame and waits for the state, human and horizon frames of the next step. The
in-process engine and the services run the same loop (``run_lanes``) with the same seeded
draws, so they give the same C_total.

Robustness: a message that does not come within ``nudge_after_s`` makes the planner publish
its last command again, which the robot side answers by publishing its state again and the
predictor its horizon; before the first command, a command of step −1 asks for state 0
again (at once when the setup is answered without it: frames that came before the keys may
have been crowded out). Trust: only frames of this run, from its robot's keys, with its lane
count are taken; and the robot must have executed what it was sent, or less of it (a robot
may slow a command down, never speed it up or turn it): anything else means someone else
is commanding it, and the run stops.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError
from cotransport.numerics.closed_loop import ClosedLoopResult, Observation, run_lanes
from cotransport.numerics.human import candidate_noise
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import LOCAL, Plan, Planner, Scorer, Variant
from cotransport.runtime.zenoh_config import declare_publisher
from cotransport.spec import RunSpec
from cotransport.wire import auth, keys, kinds
from cotransport.wire.frames import Frame
from cotransport.wire.messages import BadMessage, Contract, now_us

log = logging.getLogger("cotransport.planner.runs")

#: An executed command may exceed the one sent by this much (float rounding of a clip).
EXECUTED_TOLERANCE = 1e-9
#: Candidates of the first lane a step event carries at most, for observers to draw.
CANDIDATES_IN_EVENT = 16
#: The largest |J*| and |θ| (rad) a step event carries (run_event.json): every JSON reader
#: holds them exactly; a candidate beyond is left out of the event, never the run.
COST_IN_EVENT_MAX, ANGLE_IN_EVENT_MAX = 1e15, 1e9


class RunError(CotransportError):
    """A run could not go on (a service did not answer, a message never came).

    Attributes:
        rejected: What the planner refused of the run's frames until then, by kind and why.
    """

    def __init__(self, *args: object) -> None:
        super().__init__(*args)
        self.rejected: dict[str, dict[str, int]] = {}


class Cancel(Protocol):
    """What stops a run at its next step or wait (a ``threading.Event``)."""

    def is_set(self) -> bool: ...


class RunCancelledError(RunError):
    """The run was cancelled (its ``cancel`` was set): it stopped, nothing failed."""

    def __init__(self) -> None:
        super().__init__("cancelled")


class Mailbox:
    """The frames of one run by (kind, step); the run waits on what it needs next.

    Only frames signed with the run's keys count (:mod:`~cotransport.wire.auth`): the robot
    side's for ``state`` and ``human``, the predictor's for ``horizon``. Frames that come
    before the keys do (the robot side publishes step 0 as it answers the setup) wait, the
    newest few per step, until :meth:`trust` checks them; from then on each is checked as
    it comes, so no number of unsigned ones keeps a signed one out (one crowded out before
    the keys came is asked for again: :meth:`has`). Only the next :data:`STEPS_AHEAD` steps
    are kept, so nothing published far ahead fills memory. A signed state that says the
    robot side halted the run (``halt``) ends every wait with its reason. ``rejected``
    counts what was refused, by kind and reason.
    """

    KINDS: ClassVar[dict[str, str]] = kinds.PLANNER_WAITS_FOR  # by key segment
    STEPS_AHEAD = 2
    UNVERIFIED_PER_STEP = 4

    def __init__(
        self, session: zenoh.Session, contract: Contract, robot: str, run_id: str, lanes: int
    ) -> None:
        self.contract = contract
        self.robot = robot
        self.run_id = run_id
        self.lanes = lanes
        self.last_tag: dict[str, bytes] = {}  # the tag of the frame :meth:`wait` returned last
        self.halted = ""  # why the robot side halted the run ("" while it goes on)
        self.crowded = False  # frames not the run's came before its keys, maybe pushing out its own
        self._frames: dict[tuple[str, int], tuple[Frame, bytes]] = {}  # with their tags
        self.rejected: Counter[tuple[str, str]] = Counter()  # (kind, reason) -> frames
        # before the keys: the newest few of each (kind, step), with their payloads and tags
        self._unverified: dict[tuple[str, int], deque[tuple[Frame, bytes, bytes | None]]] = {}
        self._keys: dict[str, bytes] = {}
        self._consumed: dict[str, int] = dict.fromkeys(self.KINDS, -1)
        self._ready = threading.Condition()
        self._subscribers = [
            session.declare_subscriber(kinds.KEY_OF_SEGMENT[name](robot), self._handler(name))
            for name in self.KINDS
        ]

    def trust(self, names: Sequence[str], key: bytes) -> None:
        """Take ``names``' frames signed with ``key`` from now on (and those waiting)."""
        with self._ready:
            for name in names:
                self._keys[name] = key
            for (name, step), waiting in list(self._unverified.items()):
                if name in names:
                    del self._unverified[(name, step)]
                    self.crowded |= len(waiting) == waiting.maxlen  # some may be gone
                    for frame, payload, tag in waiting:
                        self.crowded |= not self._take(name, step, frame, payload, tag)
            self._ready.notify_all()

    def has(self, name: str, step: int) -> bool:
        """Whether the signed ``name`` frame of ``step`` is here."""
        with self._ready:
            return (name, step) in self._frames

    def _take(self, name: str, step: int, frame: Frame, payload: bytes, tag: bytes | None) -> bool:
        """(holds _ready) Keep a frame of this run if its signature is the run's; whether
        it is the run's."""
        if not auth.signed_by(self._keys[name], payload, tag):
            self.contract.rejected[self.KINDS[name]] += 1
            self.rejected[(self.KINDS[name], "not signed")] += 1
            why = "not signed by the run's " + ("predictor" if name == "horizon" else "robot")
            self.contract.report(log, BadMessage(self.KINDS[name], "$", why))
            return False
        if name == "state" and "halt" in frame.header:
            self.halted = self.halted or frame.header["halt"]
        elif (name, step) not in self._frames:
            self._frames[(name, step)] = (frame, tag or b"")  # the first signed one counts
        return True

    def _handler(self, name: str) -> Callable[[zenoh.Sample], None]:
        kind = self.KINDS[name]

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            try:
                frame = self.contract.decode_frame(kind, payload)
                head = frame.header
                if head["robot"] != self.robot:
                    raise BadMessage(kind, "robot", "does not match the key")
                if head["run_id"] != self.run_id:
                    return  # another run on this robot (an earlier one finishing)
                if head["lanes"] != self.lanes:
                    raise BadMessage(kind, "lanes", f"the run has {self.lanes}")
            except BadMessage as exc:
                self.contract.report(log, exc)
                with self._ready:
                    why = exc.field if exc.field in ("robot", "lanes") else "malformed"
                    self.rejected[(kind, why)] += 1
                return
            step, tag = head["step"], auth.attachment_of(sample)
            with self._ready:
                if name == "state" and "halt" in head and name in self._keys:
                    self._take(name, step, frame, payload, tag)  # whatever its step
                    self._ready.notify_all()
                    return
                if not self._consumed[name] < step <= self._consumed[name] + self.STEPS_AHEAD:
                    return  # old, or further ahead than any service of the run can be
                if name in self._keys:
                    self._take(name, step, frame, payload, tag)
                    self._ready.notify_all()
                else:  # the newest few: the robot side's comes as its setup is answered
                    waiting = self._unverified.setdefault(
                        (name, step), deque(maxlen=self.UNVERIFIED_PER_STEP)
                    )
                    waiting.append((frame, payload, tag))

        return on_sample

    def wait(
        self,
        name: str,
        step: int,
        timeout_s: float,
        nudge: Callable[[], None] | None = None,
        nudge_after_s: float = 0.5,
        cancel: Cancel | None = None,
        accept: Callable[[Frame], str] | None = None,
    ) -> Frame:
        """The ``name`` frame of ``step``; calls ``nudge`` every ``nudge_after_s`` while it
        is missing (a message lost to a network fault is asked for again), and gives up
        then if ``cancel`` is set (a robot side gone need not be waited for).

        Args:
            accept: Why a signed frame is not the one waited for ("" if it is); one that is
                not is dropped, counted, and asked for again at once (``nudge``).
        """
        end = time.monotonic() + timeout_s
        next_nudge = time.monotonic() + nudge_after_s
        with self._ready:
            while True:
                while (name, step) not in self._frames:
                    if self.halted:
                        raise RunError(f"the robot side halted the run: {self.halted}")
                    if cancel is not None and cancel.is_set():
                        raise RunCancelledError()
                    now = time.monotonic()
                    if now >= end:
                        raise RunError(f"no {name} message for step {step} within {timeout_s} s")
                    if nudge is not None and now >= next_nudge:
                        nudge()
                        next_nudge = now + nudge_after_s
                    self._ready.wait(min(end, next_nudge) - now)
                why = accept(self._frames[(name, step)][0]) if accept is not None else ""
                if not why:
                    break
                del self._frames[(name, step)]
                self.rejected[(self.KINDS[name], why)] += 1
                next_nudge = time.monotonic()
            self._consumed[name] = step
            for key in [k for k in self._frames if k[0] == name and k[1] < step]:
                del self._frames[key]  # bounded: nothing older than what was consumed
            frame, self.last_tag[name] = self._frames.pop((name, step))
            return frame

    def rejections(self) -> dict[str, dict[str, int]]:
        """What was refused so far, by kind and why (``run_event.json``'s ``rejected``)."""
        with self._ready:
            out: dict[str, dict[str, int]] = {}
            for (kind, why), count in sorted(self.rejected.items()):
                out.setdefault(kind, {})[why] = count
            return out

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def setup_service(
    session: zenoh.Session,
    contract: Contract,
    key: str,
    message: dict[str, Any],
    spec: RunSpec,
    timeout_s: float,
) -> dict[str, Any]:
    """Get on a setup queryable until a service answers (it may still be starting); the
    service must act on exactly the run's specification."""
    payload = contract.encode("run_setup", message)
    end = time.monotonic() + timeout_s
    busy = ""
    while True:
        # One get waits for the whole time left: a service that is slow to answer (busy
        # with other runs) must not be asked twice for one run. A get that finds no
        # queryable ends at once; then the service is asked again (it may be starting).
        remaining = max(end - time.monotonic(), 0.1)
        for reply in session.get(key, payload=payload, timeout=remaining):
            if reply.ok is not None:
                answer = contract.decode("setup_reply", reply.ok.payload.to_bytes())
                if answer.get("busy"):
                    busy = answer.get("error", "busy")
                    break  # the robot's run may end or be abandoned: ask again
                if not answer["ok"]:
                    raise RunError(f"{key}: {answer.get('error', 'refused')}")
                if answer.get("spec_sha256") != spec.digest():
                    raise RunError(f"{key}: {answer['service']} acts on another specification")
                if "run_key" not in answer:
                    raise RunError(f"{key}: {answer['service']} gave no run key")
                return answer
        if time.monotonic() > end:
            raise RunError(f"{key}: {busy or f'no service answered within {timeout_s} s'}")
        time.sleep(0.1)


def explained(sent: FloatArray, executed: FloatArray) -> bool:
    """Whether the robot executed ``sent`` or less of it, entry by entry (slowed down, never
    sped up or reversed)."""
    tolerance = EXECUTED_TOLERANCE * np.maximum(1.0, np.abs(sent))
    within = np.abs(executed) <= np.abs(sent) + tolerance
    same_way = executed * sent >= -tolerance
    return bool(np.all(within & same_way))


class RemoteWorld:
    """A run's lanes on a robot side and a predictor, as the planner sees them.

    Args:
        session: An open Zenoh session.
        contract: Message validation.
        robot: The robot namespace (a sim serves any; a bridge its own).
        run_id: The run's id, in every message.
        trials: The run's lanes: the trial index each one runs.
        spec: The run's specification, sent whole to the services.
        message_timeout_s: How long a step waits for one message before the run fails.
        setup_timeout_s: How long the setup waits for the services.
        cancel: Ends a wait for a message when set.
    """

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        robot: str,
        run_id: str,
        trials: list[int],
        spec: RunSpec,
        message_timeout_s: float = 10.0,
        setup_timeout_s: float = 30.0,
        cancel: Cancel | None = None,
    ) -> None:
        self.session = session
        self.cancel = cancel
        self.contract = contract
        self.robot = robot
        self.run_id = run_id
        self.trials = trials
        self.spec = spec
        self.message_timeout_s = message_timeout_s
        self.setup_timeout_s = setup_timeout_s
        self.n_points = 0
        self._mailbox = Mailbox(session, contract, robot, run_id, len(trials))
        self._commands = declare_publisher(session, keys.command(robot))
        self._last: tuple[bytes, int, FloatArray] | None = None  # payload, step, u
        self._robot_key = b""  # from the robot side's setup reply
        self._predictor_key = b""  # from the predictor's
        self._human_tags: dict[int, bytes] = {}  # the robot side's human frames' tags
        self._horizon_at = 0.0  # perf_counter() when the step's horizon came
        self._observed_xy = np.zeros(2)
        self.plan_s = 0.0  # the last step's planning time: horizon in to command out (s)
        self.periods_missed: list[bool] = []  # (steps so far,) u = 0 at the robot: too late
        self._missed = 0  # the robot side's count of such periods
        self.base_xy = np.zeros(2)  # the first lane's base at the last step planned (m)

    def setup(self) -> int:
        """Set the run up on the predictor, then on the robot side; returns T."""
        message = {
            "robot": self.robot,
            "run_id": self.run_id,
            "trials": self.trials,
            "spec": self.spec.model_dump(mode="json"),
        }
        timeout, spec = self.setup_timeout_s, self.spec
        predictor = setup_service(
            self.session, self.contract, keys.predictor_setup(self.robot), message, spec, timeout
        )
        self._predictor_key = bytes.fromhex(predictor["run_key"])
        self._mailbox.trust(["horizon"], self._predictor_key)
        answer = setup_service(
            self.session, self.contract, keys.robot_setup(self.robot), message, spec, timeout
        )
        self._robot_key = bytes.fromhex(answer["run_key"])
        self._mailbox.trust(["state", "human"], self._robot_key)
        self.n_points = int(answer["n_points"])
        if self._mailbox.crowded and not (
            self._mailbox.has("state", 0) and self._mailbox.has("human", 0)
        ):
            self._resend()  # crowded out before the keys came: asked for again at once
        return self.n_points

    def _command(self, payload: bytes) -> None:
        """Signed for the robot side (it executes it) and the predictor (it keeps the run
        live on its planner's commands alone)."""
        tags = auth.sign(self._robot_key, payload) + auth.sign(self._predictor_key, payload)
        self._commands.put(payload, attachment=tags)

    def _resend(self, observed_tag: bytes = b"") -> None:
        """The robot side answers a repeated command with its current state again (before
        the first command, one of step −1 asks for state 0 again), and the predictor its
        horizon; with ``observed_tag`` (the robot side's human frame of the step waited
        for), the predictor computes that horizon from that frame."""
        if self._last is not None and not observed_tag:
            self._command(self._last[0])
            return
        step, u = (
            self._last[1:] if self._last is not None else (-1, np.zeros((len(self.trials), 9)))
        )
        header = {
            "robot": self.robot, "run_id": self.run_id, "step": step,
            "stamp_us": now_us(), "lanes": len(self.trials),
            **({"observed_tag": observed_tag.hex()} if observed_tag else {}),
        }  # fmt: skip
        self._command(self.contract.encode_frame("command", header, [("u", u)], check=False))

    def _wait(self, name: str, step: int) -> Frame:
        return self._mailbox.wait(
            name, step, self.message_timeout_s, self._resend, cancel=self.cancel
        )

    def _observe(self, step: int) -> Observation:
        frame = self._wait("state", step)
        state, missed = frame.arrays, frame.header.get("missed", 0)
        if step > 0:  # the period before it ran with u = 0: its command came too late
            self.periods_missed.append(missed > self._missed)
        self._missed = max(self._missed, missed)
        human = self._wait("human", step).arrays
        self._human_tags[step] = self._mailbox.last_tag["human"]
        self._human_tags.pop(step - 2, None)
        self._observed_xy = np.array(state["base_xy"][0])
        return Observation(
            np.array(state["base_xy"]),
            np.array(state["theta"]),
            np.array(state["ee_pose"]),
            np.array(state["u_executed"]),
            np.array(human["pose"]),
        )

    def start(self) -> Observation:
        return self._observe(0)

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        tag = self._human_tags[step]

        def from_the_robot_side(frame: Frame) -> str:
            # Someone else published a human frame of this step first, and the predictor
            # took it: it is told the robot side's, and computes the horizon again.
            return "" if frame.header.get("observed_tag") == tag.hex() else "other observation"

        frame = self._mailbox.wait(
            "horizon", step, self.message_timeout_s, lambda: self._resend(tag),
            cancel=self.cancel, accept=from_the_robot_side,
        )  # fmt: skip
        self._horizon_at = time.perf_counter()
        self.base_xy = self._observed_xy
        return np.array(frame.arrays["poses"])

    def step(self, step: int, u: FloatArray) -> Observation:
        header = {
            "robot": self.robot,
            "run_id": self.run_id,
            "step": step,
            "stamp_us": now_us(),
            "lanes": len(u),
        }
        payload = self.contract.encode_frame("command", header, [("u", u)], check=False)
        self._last = (payload, step, u)
        self._command(payload)
        self.plan_s = time.perf_counter() - self._horizon_at
        observed = self._observe(step + 1)
        if not explained(u, observed.u_executed):
            raise RunError(
                f"step {step}: the robot executed {observed.u_executed.tolist()[:3]}..., not "
                "what it was sent or less: another participant is commanding it"
            )
        return observed

    def rejections(self) -> dict[str, dict[str, int]]:
        """The frames of the run's keys refused so far, by kind and why."""
        return self._mailbox.rejections()

    def close(self) -> None:
        """End the run on the robot side (it stops the robot) and on the predictor, freeing
        the namespace for the next setup at once; then stop listening."""
        if self._robot_key:
            header = {
                "robot": self.robot, "run_id": self.run_id, "step": 0,
                "stamp_us": now_us(), "lanes": len(self.trials), "final": True,
            }  # fmt: skip
            zero = np.zeros((len(self.trials), 9))
            payload = self.contract.encode_frame("command", header, [("u", zero)])
            tags = auth.sign(self._robot_key, payload) + auth.sign(self._predictor_key, payload)
            self._commands.put(payload, attachment=tags)
        self._mailbox.close()
        self._commands.undeclare()


def wire_run_id(*parts: object) -> str:
    """A batch's run id on the wire: its parts (readable in logs) and 64 random bits, so
    that nobody on the bus can guess it before the setup is sent (a run id known early
    lets frames wait for the run before its keys exist)."""
    return ".".join([*map(str, parts), secrets.token_hex(8)])


class Lane(NamedTuple):
    """One lane of a batch: the algorithm it runs and its trial."""

    variant: Variant
    trial: int


def lanes_of(spec: RunSpec, trials: Sequence[int] | None = None) -> list[Lane]:
    """Every algorithm × trial of a run (or of some of its trials), algorithm by algorithm."""
    chosen = range(spec.trials) if trials is None else trials
    return [Lane(variant, trial) for variant in spec.algorithms for trial in chosen]


def first_lane(plan: Plan) -> dict[str, Any]:
    """What a step event shows of the first lane's pose choice: θ̄* and its J*, and at most
    :data:`CANDIDATES_IN_EVENT` of the candidates with their J* (θ₀ first). Refused ones
    (infinite J*: JSON has none) and any beyond the event's bounds are left out, so that the
    event is always valid: an observer's message never stops a run."""
    costs, candidates = plan.costs[0], plan.candidates[0]  # (N,), (N, 8)
    with np.errstate(invalid="ignore"):
        fits = (np.abs(costs) <= COST_IN_EVENT_MAX) & np.all(
            np.abs(candidates) <= ANGLE_IN_EVENT_MAX, axis=1
        )  # False for inf and NaN
    shown = np.flatnonzero(fits)[:CANDIDATES_IN_EVENT]
    best = int(plan.best[0])
    view: dict[str, Any] = {
        "candidates": candidates[shown].tolist(),
        "costs": costs[shown].tolist(),
    }
    if fits[best]:
        view |= {"chosen": plan.theta_bar[0].tolist(), "cost": float(costs[best])}
    return view


def run_batch(
    session: zenoh.Session,
    contract: Contract,
    spec: RunSpec,
    lanes: Sequence[Lane],
    robot: str,
    run_id: str,
    scorer: Scorer,
    kinematics: FetchKinematics,
    *,
    message_timeout_s: float = 10.0,
    setup_timeout_s: float = 30.0,
    cancel: Cancel | None = None,
    on_step: Callable[[int, list[Plan]], None] | None = None,
) -> ClosedLoopResult:
    """Run a batch of lanes through the services, every lane in lockstep with the others:
    the in-process engine's loop (:func:`~cotransport.numerics.closed_loop.run_lanes`) with
    the robot side and the predictor as its world and ``scorer`` (the pool) scoring.

    Raises:
        RunError: A service refused the setup, a message did not come in time, the robot did
            something it was not told.
        RunCancelledError: ``cancel`` was set.
    """
    world = RemoteWorld(
        session, contract, robot, run_id, [lane.trial for lane in lanes], spec,
        message_timeout_s, setup_timeout_s, cancel,
    )  # fmt: skip
    events = declare_publisher(session, keys.events(robot))

    def event(kind: str, **fields: Any) -> None:
        message = {"robot": robot, "run_id": run_id, "kind": kind, "stamp_us": now_us()}
        events.put(contract.encode("run_event", {**message, **fields}))

    groups = []
    for variant in dict.fromkeys(lane.variant for lane in lanes):
        rows = np.array([i for i, lane in enumerate(lanes) if lane.variant is variant])
        groups.append((Planner(kinematics, spec.planner_config(variant), scorer), rows))
    last = time.perf_counter()

    def step_done(step: int, plans: list[Plan]) -> None:
        nonlocal last
        now = time.perf_counter()
        sources: Counter[str] = Counter()
        faults: dict[str, str] = {}
        for plan in plans:
            sources.update(plan.sources)
            faults.update(plan.faults)
        event("step", step=step, lanes=len(lanes), tick_us=(now - last) * 1e6,
              sources=dict(sources), plan_us=world.plan_s * 1e6, base_xy=world.base_xy.tolist(),
              **first_lane(plans[0]),
              **({"faults": faults} if faults else {}))  # fmt: skip
        last = now
        if on_step is not None:
            on_step(step, plans)
        if cancel is not None and cancel.is_set():
            event("cancelled", step=step)
            raise RunCancelledError()

    try:
        n_points = world.setup()
        noise = np.stack(
            [candidate_noise(spec.seed, lane.trial, n_points, spec.candidates) for lane in lanes]
        )
        event("started", lanes=len(lanes))
        result = run_lanes(
            groups, world, spec.weights(), noise, scorer, step_done,
            actuators=spec.actuator_model(), compensate=spec.compensation,
        )  # fmt: skip
        rejected = world.rejections()
        event("finished", lanes=len(lanes), steps=n_points - 1, rejected=rejected)
        missed = np.array(world.periods_missed, dtype=bool)
        return result._replace(periods_missed=missed, rejected=rejected)
    except CotransportError as exc:
        rejected = world.rejections()
        if isinstance(exc, RunError):
            exc.rejected = rejected
        if not isinstance(exc, RunCancelledError):
            event("failed", error=str(exc)[:2000], rejected=rejected)
        raise
    finally:
        world.close()
        events.undeclare()


def trial_lines(
    spec: RunSpec, lanes: list[Lane], result: ClosedLoopResult, batch_s: float
) -> list[dict[str, Any]]:
    """One summary per lane (trial) of a batch's result: its costs, and the batch's steps,
    misses, wall time and who scored what share of its candidates."""
    misses = result.deadline_misses(spec.planner_config(lanes[0].variant).dt_s)
    scored = Counter[str]()
    for step in result.sources:
        scored.update(step)
    total = max(sum(scored.values()), 1)
    remote = sum(n for who, n in scored.items() if who != LOCAL) / total
    return [
        {
            "variant": lane.variant.value,
            "trial": lane.trial,
            **result.totals(i),
            "steps": len(result.plan_seconds),
            "deadline_misses": misses,
            "scored_by_workers": remote,
            "scored_by": {who: n / total for who, n in sorted(scored.items())},
            "batch_s": batch_s,
        }
        for i, lane in enumerate(lanes)
    ]


def trial_summary(line: dict[str, Any]) -> str:
    """One trial's line as the command lines print it (a line of :func:`trial_lines`)."""
    return (
        f"{line['variant']:7s} trial {line['trial']}: C_total = {line['cost_total']:9.2f} "
        f"({line['steps']} steps, {line['deadline_misses']} deadline misses, "
        f"{100 * float(line['scored_by_workers']):.0f} % of candidates scored by workers)"
    )
