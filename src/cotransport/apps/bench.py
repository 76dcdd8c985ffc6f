"""``cotransport bench``: the planning step, measured side by side on the same problems.

Compared for N candidates and horizon H (one trial):

* the batched DARE (compiled kernel, as the planner calls it) and the public, validating
  :func:`~cotransport.numerics.dare.solve_dare`;
* the same evaluation as a per-candidate Python loop
  (:func:`~cotransport.numerics.dare.dare_reference`);
* a generic QP solver (OSQP) solving each candidate's horizon problem in its sparse form,
  the solver set up once and only its matrix values updated per candidate;
* the full planning step (sampling, Jacobians, DARE, control), p50 and p99;
* a FLOP-limit estimate: the step's arithmetic divided by a matrix-multiply rate measured
  in the same run;
* what the planner's own check of costs from elsewhere adds to a step (every winner and a
  random candidate of one trial in 16 scored again here), for one trial and for 400: the
  selection with and without it, interleaved on the same scored blocks;
* what the Fetch's actuators add to a step (``--actuators fetch``), for one trial and for
  400: the planner's prediction of the state a command acts from, its input with the rate
  paid, its feasible command (nearest in the cost's metric), and the robot side's own
  limit of it, beside the selection;
* the planner's cost per trial-step on an experiment's path, for 1, 100 and 400 lanes: the
  closed loop (``run_lanes``) of an experiment's workload (PO-HU, null-space sampling) with
  the frames a sim and a predictor send decoded and checked, the pool's request encoded and
  its worker's reply decoded, every winner checked here, the command encoded and signed;
  the worker's own time (a pose worker of this process answers the pool) is left out.

Σ only adds a constant trace term to the QP's objective, so the QP is checked against the
DARE with Σ = 0; the timings all use the experiment's Σ.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import zenoh

from cotransport.extras import requires_extra
from cotransport.numerics.actuators import FETCH
from cotransport.numerics.candidates import DesignName
from cotransport.numerics.closed_loop import ActuatorMirror, Observation, run_lanes
from cotransport.numerics.dare import (
    NU,
    NX,
    CostWeights,
    _solve,
    dare_reference,
    pose_change_cost,
    reference_steps,
    solve_dare,
)
from cotransport.numerics.human import candidate_noise
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import (
    LocalScorer,
    Plan,
    Planner,
    PlannerConfig,
    ScoreError,
    Variant,
    score_candidates,
)
from cotransport.numerics.pose import pose_error
from cotransport.numerics.trajectories import trajectory
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import explained, first_lane
from cotransport.spec import RunSpec
from cotransport.wire import auth, keys
from cotransport.wire.messages import Contract, now_us

with requires_extra("bench", "benchmark"):
    import osqp
    import scipy.sparse as sp

#: τ, as every run has it.
DT = RunSpec().planner_config(Variant.PO_HU).dt_s


def paper_config(weights: CostWeights, n: int = 12, horizon: int = 8) -> PlannerConfig:
    """The paper's design (random candidates, ρ = 0.05) with ``n`` candidates and horizon
    ``horizon``, made as a run's is (from its RunSpec)."""
    spec = RunSpec(candidates=n, horizon=horizon, design=DesignName.PAPER)
    return spec.planner_config(Variant.PO_HU, weights)


CASES = ((12, 3), (12, 8), (1024, 8))


def _times_us(fn: Callable[[], object], repeats: int) -> np.ndarray:
    fn()  # warm
    out = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out * 1e6


def _median_us(fn: Callable[[], object], repeats: int) -> float:
    return float(np.median(_times_us(fn, repeats)))


class HorizonQP:
    """One candidate's horizon problem as a sparse QP for OSQP.

    Variables z = [u(0..H−1), e(1..H)]; minimize Σ‖u‖²_R + Σ_{k≥1}‖e(k)‖²_Q subject to
    e(k+1) − e(k) − B u(k) = d(k) (e(0) given). The solver is set up once; each candidate
    updates the B entries of the constraint matrix and the right-hand side.
    """

    def __init__(self, H: int, weights: CostWeights) -> None:
        self.H = H
        nu, nx = NU * H, NX * H
        self.P = sp.block_diag(
            [sp.kron(sp.eye(H), 2 * weights.R), sp.kron(sp.eye(H), 2 * weights.Q)], format="csc"
        )
        self.Q = weights.Q
        # pattern: -B blocks (dense) and the e-difference blocks
        B_pattern = sp.kron(sp.eye(H), np.ones((NX, NU)))
        E = sp.eye(nx) - sp.kron(sp.eye(H, k=-1), sp.eye(NX))
        A = sp.hstack([B_pattern, E], format="csc")
        A.sort_indices()
        self.A = A
        # where the B values live in A.data (column-major order of the dense blocks)
        self._b_slots = self._locate_b_entries(A, H)
        self.solver = osqp.OSQP()
        rhs = np.zeros(nx)
        self.solver.setup(
            P=self.P, q=np.zeros(nu + nx), A=A, l=rhs, u=rhs,
            eps_abs=1e-11, eps_rel=1e-11, polishing=True, verbose=False, max_iter=200_000,
        )  # fmt: skip

    @staticmethod
    def _locate_b_entries(A: sp.csc_matrix, H: int) -> np.ndarray:
        slots = np.empty((H, NU, NX), dtype=np.intp)
        for k in range(H):
            for j in range(NU):
                col = k * NU + j
                start = A.indptr[col]
                rows = A.indices[start : A.indptr[col + 1]]
                for i in range(NX):
                    slots[k, j, i] = start + int(np.nonzero(rows == k * NX + i)[0][0])
        return slots

    def cost(self, B: np.ndarray, d: np.ndarray, e0: np.ndarray, c_H: float) -> float:
        data = self.A.data.copy()
        data[self._b_slots] = -np.broadcast_to(B.T, (self.H, NU, NX))
        rhs = d.reshape(-1).copy()
        rhs[:NX] += e0
        self.solver.update(Ax=data, l=rhs, u=rhs)
        result = self.solver.solve()
        z = result.x
        return float(0.5 * z @ (self.P @ z) + e0 @ self.Q @ e0 + c_H)


def problem(n: int, H: int, weights: CostWeights, seed: int = 0) -> dict[str, np.ndarray]:
    """N candidates around the carry posture at a point of trajectory A."""
    rng = np.random.default_rng(seed)
    kin = FetchKinematics()
    theta0 = np.array(CARRY_POSTURE)
    traj = trajectory("A", kin.ee_pose(np.zeros(2), theta0))
    r_h = traj.poses[100 : 100 + H + 1] + np.array([0.02, -0.03, 0.01, 0, 0, 0])
    thetas = np.vstack([theta0, theta0 + rng.uniform(-0.05, 0.05, (n - 1, 8))])
    ev = kin.evaluate(thetas, DT)
    base = traj.poses[100, :2] - kin.ee_pose(np.zeros(2), theta0)[:2]
    ee = ev.ee_pose_xi.copy()
    ee[:, :2] += base
    return {
        "B": ev.B,
        "r": r_h,
        "d": reference_steps(r_h),
        "e0": pose_error(ee, r_h[0]),
        "c_H": pose_change_cost(thetas, theta0, weights.kappa),
        "theta0": theta0,
        "base": base,
    }


def _matmul_gflops() -> float:
    a = np.random.default_rng(0).standard_normal((256, 256))
    t = _median_us(lambda: a @ a, 50)
    return 2 * 256**3 / (t * 1e-6) / 1e9


def step_flops(n: int, H: int) -> float:
    """Arithmetic of one planning step as implemented in _kernels.c, multiply-adds counted
    as 2 FLOP: per candidate FK and B (~500 FMA), the transform to the input's coordinates
    (G, its Cholesky factor and inverse, Q~, S~: ~600 FMA), then ~290 FMA per horizon step
    (one SPD 6x6 inverse and a few matrix-vector products)."""
    return 2.0 * n * (500 + 600 + 290 * H)


def _case(
    n: int, H: int, weights: CostWeights, kin: FetchKinematics, gflops: float, repeats: int
) -> dict[str, float]:
    """Every measurement for N = n candidates and horizon H; prints two lines."""
    prob = problem(n, H, weights)
    B, r, d, e0, c_H = prob["B"], prob["r"], prob["d"], prob["e0"], prob["c_H"]
    batch = (n,)
    d1 = d[None]

    fast = _solve(B, d1, e0, weights, c_H, batch)
    checked = solve_dare(B, r, e0, weights, c_H)
    loop_costs = np.array([dare_reference(B[i], r, e0[i], weights, c_H[i]).cost for i in range(n)])
    assert np.allclose(fast.cost, loop_costs, rtol=1e-9, atol=0)
    assert np.array_equal(fast.cost, checked.cost)

    dare_us = _median_us(lambda: _solve(B, d1, e0, weights, c_H, batch), repeats)
    checked_us = _median_us(lambda: solve_dare(B, r, e0, weights, c_H), repeats)
    loop_us = _median_us(
        lambda: [dare_reference(B[i], r, e0[i], weights, c_H[i]) for i in range(n)],
        max(3, repeats // 10 if n <= 12 else 3),
    )
    qp_us = float("nan")
    qp_line = ""
    if n <= 12:
        qp = HorizonQP(H, weights)
        exact = _solve(B, d1, e0, weights.without_uncertainty(), c_H, batch).cost
        qp_costs = np.array([qp.cost(B[i], d, e0[i], c_H[i]) for i in range(n)])
        rel = float(np.max(np.abs(qp_costs - exact) / np.abs(exact)))
        assert rel < 1e-6, f"QP and DARE disagree: {rel:.2e}"
        qp_us = _median_us(
            lambda: [qp.cost(B[i], d, e0[i], c_H[i]) for i in range(n)], max(5, repeats // 10)
        )
        qp_line = f", OSQP {qp_us:9.1f} us (max rel. cost difference {rel:.1e})"

    planner = Planner(kin, paper_config(weights, n, H))
    rng = np.random.default_rng(1)
    base, theta0, r1 = prob["base"][None], prob["theta0"][None], r[None]

    def step() -> object:
        noise = rng.uniform(-1.0, 1.0, (1, n - 1, 8))
        return planner.plan(base, theta0, r1, noise, 0)

    step_us = _times_us(step, repeats if n <= 12 else max(20, repeats // 10))
    p50, p99 = (float(v) for v in np.percentile(step_us, [50, 99]))
    flop_limit = step_flops(n, H) / (gflops * 1e3)
    print(
        f"N = {n:4d}, H = {H}: DARE batched {dare_us:8.1f} us (validating API "
        f"{checked_us:.1f} us), per-candidate loop {loop_us:9.1f} us{qp_line}"
    )
    print(
        f"    plan step p50 {p50:8.1f} us, p99 {p99:8.1f} us; FLOP limit {flop_limit:.1f} us"
        f" ({step_flops(n, H) / 1e3:.0f} kFLOP); loop/DARE {loop_us / dare_us:.0f}x"
        + (f", QP/DARE {qp_us / dare_us:.0f}x" if n <= 12 else "")
    )
    return {
        "dare_us": dare_us,
        "dare_checked_us": checked_us,
        "loop_us": loop_us,
        "qp_us": qp_us,
        "speedup_vs_loop": loop_us / dare_us,
        "speedup_vs_qp": qp_us / dare_us,
        "plan_step_p50_us": p50,
        "plan_step_p99_us": p99,
        "flop_limit_us": flop_limit,
    }


def _winner_check(weights: CostWeights, kin: FetchKinematics, repeats: int) -> dict[str, float]:
    """The planner's part of a step (selection, the command) with costs from here and with
    costs from elsewhere that it checks, interleaved on the same scored blocks (N = 12,
    H = 8): what the check adds to a step through the workers."""
    figures = {}
    config = paper_config(weights)
    local = LocalScorer(kin)
    for trials in (1, 400):
        prob = problem(12, 8, weights)
        base = np.repeat(prob["base"][None], trials, axis=0)
        theta0 = np.repeat(prob["theta0"][None], trials, axis=0)
        r = np.repeat(prob["r"][None], trials, axis=0)
        rng = np.random.default_rng(2)
        planner = Planner(kin, config)
        n = repeats if trials == 1 else max(20, repeats // 10)
        times = np.empty((2, n))
        for i in range(n + 1):
            block = planner.block(base, theta0, r, rng.uniform(-1.0, 1.0, (trials, 11, 8)), 0)
            here = local([block])[0]
            elsewhere = here._replace(u0=None, origins=("elsewhere",))
            for j, scores in enumerate((here, elsewhere)):
                t = time.perf_counter()
                planner.select(block, scores, local)
                if i:  # the first is a warm-up
                    times[j, i - 1] = time.perf_counter() - t
        (p50, p99), (c50, c99) = np.percentile(times * 1e6, [50, 99], axis=1).T
        print(
            f"check of costs from elsewhere, {trials:3d} trial(s): selection p50 {p50:8.1f} -> "
            f"{c50:8.1f} us, p99 {p99:8.1f} -> {c99:8.1f} us: +{c50 - p50:.0f} us p50, "
            f"+{c99 - p99:.0f} us p99 per step"
        )
        figures[f"check_{trials}_added_p50_us"] = float(c50 - p50)
        figures[f"check_{trials}_added_p99_us"] = float(c99 - p99)
    return figures


def _actuator_parts(
    weights: CostWeights, kin: FetchKinematics, trials: int, repeats: int
) -> dict[str, tuple[float, float]]:
    """p50 and p99 (µs) of each part of a step with the Fetch's actuators (N = 12, H = 8)."""
    prob = problem(12, 8, weights)
    base = np.repeat(prob["base"][None], trials, axis=0)
    theta0 = np.repeat(prob["theta0"][None], trials, axis=0)
    r = np.repeat(prob["r"][None], trials, axis=0)
    rng = np.random.default_rng(4)
    planner = Planner(kin, paper_config(weights))
    local = LocalScorer(kin)
    mirror = ActuatorMirror(FETCH, kin, weights, trials, DT, compensate=True)
    moving = rng.uniform(-0.2, 0.2, (trials, 9))
    mirror.motion.advance(moving)
    obs = Observation(base, theta0, np.zeros((trials, 6)), moving, np.zeros((trials, 6)))
    block = planner.block(base, theta0, r, rng.uniform(-1.0, 1.0, (trials, 11, 8)), 0)
    scores = local([block])[0]
    u = planner.select(block, scores, local).u
    parts: dict[str, Callable[[], object]] = {
        "selection": lambda: planner.select(block, scores, local),
        "prediction": lambda: mirror.plan_from(obs, r),
        "rate-aware input": lambda: mirror.rate_aware(base, theta0, r, theta0),
        "feasible command": lambda: FETCH.nearest(
            u, mirror.metric(theta0), moving, theta0, kin.limits, DT
        ),
        "robot-side limit": lambda: FETCH.limit(u, moving, theta0, kin.limits, DT),
    }
    n = repeats if trials == 1 else max(20, repeats // 10)
    out = {}
    for name, part in parts.items():
        p50, p99 = np.percentile(_times_us(part, n), [50, 99])
        out[name] = (float(p50), float(p99))
    return out


def _actuator_costs(weights: CostWeights, kin: FetchKinematics, repeats: int) -> dict[str, float]:
    """What the Fetch's actuators add to a step, beside the selection, for 1 and 400 trials."""
    figures = {}
    for trials in (1, 400):
        parts = _actuator_parts(weights, kin, trials, repeats)
        line = ", ".join(f"{name} {p50:.0f}/{p99:.0f}" for name, (p50, p99) in parts.items())
        print(f"fetch actuators, {trials:3d} trial(s), p50/p99 us: {line}")
        for name, (p50, _) in parts.items():
            figures[f"actuators_{trials}_{name.replace(' ', '_').replace('-', '_')}_p50_us"] = p50
    return figures


class _Loopback:
    """What the pool asks of a Zenoh session, answered in this process: one live pose
    worker, which scores every request as the service does; its time is kept apart."""

    def __init__(self, contract: Contract, kin: FetchKinematics) -> None:
        self.contract, self.kin = contract, kin
        self.worker_s = 0.0

    def liveliness(self) -> _Loopback:
        return self

    def declare_subscriber(self, key: str, handler: Callable[[Any], None], **_: Any) -> Any:
        token = SimpleNamespace(key_expr=keys.worker_token("bench"), kind=zenoh.SampleKind.PUT)
        handler(token)  # the worker's token, as a subscriber's history has it
        return SimpleNamespace(undeclare=lambda: None)

    def get(self, key: str, payload: bytes, **_: Any) -> list[Any]:
        started = time.thread_time()
        reply = self._answer(payload, time.perf_counter())
        self.worker_s += time.thread_time() - started
        ok = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: reply))
        return [SimpleNamespace(ok=ok, replier_id=SimpleNamespace(zid="bench"))]

    def _answer(self, payload: bytes, started: float) -> bytes:
        """The pose worker's reply (services/pose_worker) to a candidate request."""
        frame = self.contract.decode_frame("candidate_request", payload)
        arrays, problems, costs = frame.arrays, frame.header["problems"], []
        for j, block in enumerate(frame.header["blocks"]):
            i = block["problem"]
            weights = CostWeights(
                Q=arrays[f"p{i}.Q"], R=arrays[f"p{i}.R"], Sigma=arrays[f"p{i}.Sigma"],
                kappa=problems[i]["kappa"],
            )  # fmt: skip
            b = f"b{j}."
            scores = score_candidates(
                self.kin, weights, arrays[b + "candidates"], arrays[b + "base_xy"],
                arrays[b + "theta0"], arrays[b + "r_horizon"], problems[i]["dt_s"],
                ScoreError(problems[i]["score_error"]),
            )  # fmt: skip
            costs.append((f"b{j}.costs", scores.cost))
        header = {
            "request_id": frame.header["request_id"],
            "worker": "bench",
            "elapsed_us": (time.perf_counter() - started) * 1e6,
            "blocks": [{"trials": c.shape[0], "candidates": c.shape[1]} for _, c in costs],
        }
        return self.contract.encode_frame("candidate_reply", header, costs, check=False)


class _FramesWorld:
    """A run's lanes as the planner sees them through the services, the network left out:
    each step takes the state, human and horizon frames a sim and a predictor send (checked
    and decoded as the planner's mailbox does), and encodes and signs the command. The
    robots stay where they are: the same frames every step."""

    def __init__(self, contract: Contract, spec: RunSpec, kin: FetchKinematics, lanes: int):
        self.contract, self.key = contract, auth.new_key()
        self.head = {"robot": "bench", "run_id": "bench", "step": 0, "stamp_us": now_us()}
        self.head["lanes"] = lanes
        theta = np.tile(CARRY_POSTURE, (lanes, 1))
        r_tilde, H = spec.nominal(kin), spec.horizon_steps
        state = [
            ("base_xy", np.zeros((lanes, 2))),
            ("theta", theta),
            ("ee_pose", kin.ee_pose(np.zeros((lanes, 2)), theta)),
            ("u_executed", np.zeros((lanes, 9))),
        ]
        horizon = np.broadcast_to(r_tilde[: H + 1], (lanes, H + 1, 6))
        self.frames = {
            "robot_state": contract.encode_frame("robot_state", self.head, state),
            "human_observation": contract.encode_frame(
                "human_observation", self.head, [("pose", np.tile(r_tilde[0], (lanes, 1)))]
            ),
            "reference_horizon": contract.encode_frame(
                "reference_horizon", {**self.head, "horizon": H, "observed_tag": ""},
                [("poses", horizon)],
            ),
        }  # fmt: skip
        self.tags = {kind: auth.sign(self.key, payload) for kind, payload in self.frames.items()}

    def _take(self, kind: str) -> dict[str, Any]:
        payload = self.frames[kind]
        frame = self.contract.decode_frame(kind, payload)
        assert frame.header["run_id"] == "bench"
        assert frame.header["lanes"] == self.head["lanes"]
        assert auth.signed_by(self.key, payload, self.tags[kind])
        return frame.arrays

    def start(self) -> Observation:
        state, human = self._take("robot_state"), self._take("human_observation")
        return Observation(
            np.array(state["base_xy"]), np.array(state["theta"]), np.array(state["ee_pose"]),
            np.array(state["u_executed"]), np.array(human["pose"]),
        )  # fmt: skip

    def horizon(self, step: int, observed: np.ndarray) -> np.ndarray:
        return np.array(self._take("reference_horizon")["poses"])

    def step(self, step: int, u: np.ndarray) -> Observation:
        header = {**self.head, "step": step, "stamp_us": now_us(), "lanes": len(u)}
        payload = self.contract.encode_frame("command", header, [("u", u)], check=False)
        self.tags["command"] = auth.sign(self.key, payload) + auth.sign(self.key, payload)
        observed = self.start()
        assert explained(np.zeros_like(u), observed.u_executed)  # what was executed: checked
        return observed


def _experiment_step_us(kin: FetchKinematics, lanes: int, steps: int) -> float:
    """The planner's CPU time per trial-step of ``steps`` steps of ``lanes`` lanes on an
    experiment's path (module docstring), the worker's left out (µs). CPU time of this
    thread, not wall time: what bounds an experiment is the core the planner takes."""
    spec = RunSpec(algorithms=[Variant.PO_HU])  # the workload of bench-experiments
    contract = Contract()
    session = _Loopback(contract, kin)
    pool = WorkerPool(session, contract, kin, local_choice=False)  # type: ignore[arg-type]
    if not pool.wait_for(1, 10.0):
        raise RuntimeError("the pool did not take its worker")
    world = _FramesWorld(contract, spec, kin, lanes)
    planner = Planner(kin, spec.planner_config(Variant.PO_HU), pool)
    noise = np.stack(
        [candidate_noise(spec.seed, i, steps + 1, spec.candidates) for i in range(lanes)]
    )

    def step_event(step: int, plans: list[Plan]) -> None:  # what run_batch publishes
        sources = dict(plans[0].sources)
        message = {"robot": "bench", "run_id": "bench", "kind": "step", "stamp_us": now_us()}
        contract.encode("run_event", {**message, "step": step, "lanes": lanes, "tick_us": 0.0,
                                      "sources": sources, "plan_us": 0.0, "base_xy": [0.0, 0.0],
                                      **first_lane(plans[0])})  # fmt: skip

    session.worker_s = 0.0
    started = time.thread_time()
    run_lanes([(planner, slice(None))], world, spec.weights(), noise, pool, step_event)
    elapsed = time.thread_time() - started - session.worker_s
    pool.close()
    return elapsed / (steps * lanes) * 1e6


def _experiment_path(kin: FetchKinematics, repeats: int) -> dict[str, float]:
    """Per trial-step planner time at 1, 100 and 400 lanes, the median of a few runs."""
    figures = {}
    for lanes in (1, 100, 400):
        steps = max(10, repeats // 2) if lanes == 1 else max(5, repeats // 20)
        _experiment_step_us(kin, lanes, 2)  # warm
        runs = [_experiment_step_us(kin, lanes, steps) for _ in range(5)]
        us = float(np.median(runs))
        print(
            f"experiment path, {lanes:3d} lane(s): planner {us:6.1f} us CPU per trial-step "
            f"({1e6 / us:,.0f} trial-steps/s on one core)"
        )
        figures[f"experiment_{lanes}_per_trial_step_us"] = us
    return figures


def run_benchmark(json_path: Path | None = None, repeats: int = 300) -> dict[str, float]:
    """Run all cases; ``json_path`` receives the N = 12, H = 8 figures."""
    weights = CostWeights.paper(1000, 0.4)
    kin = FetchKinematics()
    gflops = _matmul_gflops()
    print(f"matrix multiply (256x256, numpy BLAS on all cores): {gflops:.1f} GFLOP/s")
    cases = {(n, H): _case(n, H, weights, kin, gflops, repeats) for n, H in CASES}
    headline = {
        **cases[(12, 8)],
        "matmul_gflops": gflops,
        **_winner_check(weights, kin, repeats),
        **_actuator_costs(weights, kin, repeats),
        **_experiment_path(kin, repeats),
    }
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(headline, indent=2))
        print(f"wrote {json_path}")
    return headline
