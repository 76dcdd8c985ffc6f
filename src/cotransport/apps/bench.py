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
  limit of it, beside the selection.

Σ only adds a constant trace term to the QP's objective, so the QP is checked against the
DARE with Σ = 0; the timings all use the experiment's Σ.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cotransport.extras import requires_extra
from cotransport.numerics.actuators import FETCH
from cotransport.numerics.closed_loop import ActuatorMirror, Observation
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
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import LocalScorer, Planner, PlannerConfig
from cotransport.numerics.pose import pose_error
from cotransport.numerics.trajectories import trajectory

with requires_extra("bench", "benchmark"):
    import osqp
    import scipy.sparse as sp

DT = 0.1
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

    planner = Planner(kin, PlannerConfig(weights=weights, horizon=H, n_candidates=n))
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
    config = PlannerConfig(weights=weights, horizon=8, n_candidates=12)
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
    planner = Planner(kin, PlannerConfig(weights=weights, horizon=8, n_candidates=12))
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
    }
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(headline, indent=2))
        print(f"wrote {json_path}")
    return headline
