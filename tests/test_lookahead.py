"""Pose selection over sequences (numerics/lookahead.py) against a plain enumeration of the
sequences, one candidate at a time; the same choice from costs of elsewhere, and a lie
about them reported."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from cotransport.numerics.backends import integrate
from cotransport.numerics.candidates import CandidateDesign, Part, Sampling
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.lookahead import window
from cotransport.numerics.planning import (
    Block,
    BlockScores,
    LocalScorer,
    Planner,
    PlannerConfig,
    score_candidates,
)
from cotransport.numerics.pose import pose_error
from cotransport.numerics.trajectories import trajectory_b

N = 6  # candidates, θ₀ included
H = 8
TRIALS = 6
RINGS = (Part(Sampling.RING, 0.02), Part(Sampling.RING, 0.1))


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


def problem(kin: FetchKinematics, depth: int) -> tuple[np.ndarray, ...]:
    """Trials near the carry posture, at a sharp turn of B, their reference d − 1 steps
    longer than the horizon."""
    rng = np.random.default_rng(11)
    theta0 = np.array(CARRY_POSTURE) + rng.normal(0.0, 0.05, (TRIALS, 8))
    base_xy = rng.normal(0.0, 0.01, (TRIALS, 2))
    here = kin.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    r_tilde = trajectory_b(here).poses
    start = 120  # before a turn, moved to where the EE is
    r = np.repeat(r_tilde[None, start : start + H + depth], TRIALS, axis=0)
    r[..., :3] += here[:3] - r_tilde[start, :3] + rng.normal(0.0, 0.03, (TRIALS, 1, 3))
    noise = rng.uniform(-1.0, 1.0, (TRIALS, N - 1, 8))
    return base_xy, theta0, r, noise


def enumerated(
    kin: FetchKinematics, planner: Planner, base_xy: np.ndarray, theta0: np.ndarray,
    r: np.ndarray, noise: np.ndarray, beam: int,
) -> np.ndarray:  # fmt: skip
    """Each trial's first pose of the best two-step sequence, sequence by sequence: the
    stage cost of the first pose along the motion its u*(0) predicts, and the least J* of
    the candidates drawn around the pose it leads to, among the ``beam`` first poses of
    least J*."""
    cfg, weights = planner.config, planner.config.weights
    chosen = []
    for t in range(TRIALS):
        one = (base_xy[t : t + 1], theta0[t : t + 1])
        first = planner.candidate_set(theta0[t : t + 1], noise[t : t + 1])[0]  # (N, 8)
        costs = score_candidates(
            kin, weights, first[None], *one, r[t : t + 1, : H + 1], cfg.dt_s, cfg.score_error
        ).cost[0]
        totals = {}
        for c in np.argsort(costs, kind="stable")[:beam]:
            pose = score_candidates(
                kin, weights, first[None, c : c + 1], *one, r[t : t + 1, : H + 1], cfg.dt_s,
                cfg.score_error,
            )  # fmt: skip
            e = pose_error(pose.ee_pose[0, 0], r[t, 0])
            u0 = pose.u0[0, 0]
            delta = first[c] - theta0[t]
            stage = e @ weights.Q @ e + u0 @ weights.R @ u0 + weights.kappa * delta @ delta
            u = u0.copy()
            u[1:] += delta / cfg.dt_s
            base1, theta1, _ = integrate(kin, *one, u[None], cfg.dt_s)
            r1 = window(r[t : t + 1], 1, H)
            second = planner.candidate_set(theta1, noise[t : t + 1])
            then = score_candidates(
                kin, weights, second, base1, theta1, r1, cfg.dt_s, cfg.score_error
            ).cost[0]
            totals[int(c)] = stage + then.min()
        chosen.append(min(totals, key=lambda c: totals[c]))
    return np.array(chosen)


@pytest.mark.parametrize("beam", [2, N])  # a beam, and the whole tree
def test_two_steps_are_the_enumeration(kin: FetchKinematics, beam: int) -> None:
    design = CandidateDesign(RINGS, lookahead=2, beam=beam)
    planner = Planner(
        kin, PlannerConfig(CostWeights.paper(1000, 0.4), n_candidates=N, design=design)
    )
    base_xy, theta0, r, noise = problem(kin, 2)
    plan = planner.plan(base_xy, theta0, r, noise, 0)
    expected = enumerated(kin, planner, base_xy, theta0, r, noise, beam)
    np.testing.assert_array_equal(plan.best, expected)
    rows = np.arange(TRIALS)
    np.testing.assert_array_equal(plan.theta_bar, plan.candidates[rows, expected])
    # the step's own set is scored as greedy's is, and the sequences choose otherwise
    greedy = Planner(kin, PlannerConfig(CostWeights.paper(1000, 0.4), n_candidates=N,
                                        design=CandidateDesign(RINGS)))  # fmt: skip
    alone = greedy.plan(base_xy, theta0, r, noise, 0)
    np.testing.assert_array_equal(alone.costs, plan.costs)
    assert (alone.best != plan.best).any()  # the problem tells the two apart


class Worker:
    """Scores as this process does, under a worker's name; ``lie`` halves every cost."""

    def __init__(self, kin: FetchKinematics, lie: bool = False) -> None:
        self.local, self.lie = LocalScorer(kin), lie
        self.blocks: list[int] = []  # the blocks of each call
        self.faults: dict[str, str] = {}

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]:
        self.blocks.append(len(blocks))
        out = []
        for s in self.local(blocks):
            out.append(s._replace(costs=s.costs * (0.5 if self.lie else 1.0), origins=("w1",)))
        return out

    def fault(self, origin: str, reason: str) -> None:
        self.faults[origin] = reason


def test_a_pool_ranks_the_sequences_and_a_lie_is_reported(kin: FetchKinematics) -> None:
    design = CandidateDesign(RINGS, lookahead=3, beam=3)
    config = PlannerConfig(CostWeights.paper(1000, 0.4), n_candidates=N, design=design)
    base_xy, theta0, r, noise = problem(kin, 3)
    mine = Planner(kin, config).plan(base_xy, theta0, r, noise, 0)
    worker = Worker(kin)
    theirs = Planner(kin, config, worker).plan(base_xy, theta0, r, noise, 0)
    np.testing.assert_array_equal(theirs.best, mine.best)
    np.testing.assert_array_equal(theirs.u, mine.u)
    assert worker.blocks == [1, 1, 1]  # the step's sets, then one call per further step
    assert theirs.sources["w1"] == TRIALS * N * (1 + 3 + 3)  # the beam's sets scored out
    assert not worker.faults
    assert not theirs.faults
    liar = Worker(kin, lie=True)
    lied = Planner(kin, config, liar).plan(base_xy, theta0, r, noise, 0)
    assert "w1" in liar.faults
    assert "w1" in lied.faults
