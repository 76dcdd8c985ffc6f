"""The planner's compiled selection against a straightforward numpy reference, bit for bit:
candidate sets, winners, u*(0), the clipped command and who scored what, on random sets
with refused (infinite) candidates, poses at and past the joint limits, and costs from one
origin or several, one of them lying."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from cotransport.numerics.candidates import Sampling
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics, Limits
from cotransport.numerics.planning import (
    LOCAL,
    Block,
    BlockScores,
    LocalScorer,
    Plan,
    Planner,
    PlannerConfig,
    ScoreError,
)
from cotransport.numerics.trajectories import trajectory_a

DT = 0.1
#: A pose whose EE pitch is at ±π/2: its J* is +inf (tests/test_planning.py).
LOCKED = (0.0, 0.0, -0.6, 0.0, 1.6, 0.0, np.pi / 2 - 1.0, 0.0)


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


@pytest.fixture(scope="module")
def planner(kin: FetchKinematics) -> Planner:
    config = PlannerConfig(weights=CostWeights.paper(1000, 0.4), radius_rad=0.3)
    return Planner(kin, config)


def bits(a: np.ndarray) -> np.ndarray:
    """The IEEE bit patterns: equal arrays with a -0.0 for a 0.0 differ here."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


# ---------------------------------------------------------------- the reference (517ff0c)


def reference_clip(limits: Limits, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Limits.clip_command as numpy operations on whole arrays."""
    low, high = limits.rate_bounds(theta, DT)
    out = np.array(u, dtype=np.float64)
    out[np.isnan(out)] = 0.0
    out[..., 0] = np.maximum(np.minimum(out[..., 0], limits.u_max[0]), -limits.u_max[0])
    out[..., 1:] = np.maximum(np.minimum(out[..., 1:], high), low)
    return out


def reference_candidates(limits: Limits, theta0: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    samples = np.clip(theta0[:, None, :] + offsets, limits.theta_lower, limits.theta_upper)
    return np.concatenate([theta0[:, None, :], samples], axis=1)


def reference_plan(limits: Limits, block: Block, cost: np.ndarray, u0: np.ndarray) -> Plan:
    """Algorithm 1, lines 9-11, from every candidate's J* and u*(0)."""
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(best))
    theta_bar = block.candidates[rows, best]
    u = u0[rows, best].copy()
    u[:, 1:] += (theta_bar - block.theta0) / DT
    u_clipped = reference_clip(limits, u, block.theta0)
    return Plan(u_clipped, u0[rows, best], theta_bar, block.candidates, cost, best, {})


def reference_checked_plan(
    local: LocalScorer, block: Block, claimed: np.ndarray, wrong: np.ndarray
) -> Plan:
    """The plan from costs of elsewhere (``claimed``) that lie about the trials ``wrong``:
    the claimed winners scored here as one-candidate rows, as the check scores them, and
    the wrong trials' sets scored here again, their winners' u*(0) from that."""
    k, n = claimed.shape
    rows = np.arange(k)
    winners = block.candidates[rows, np.argmin(claimed, axis=1)]
    u0 = np.zeros((k, n, 9))  # only the winners' entries are read
    u0[rows, np.argmin(claimed, axis=1)] = local.score(
        block._replace(candidates=winners[:, None])
    ).u0[:, 0]
    cost = claimed.copy()
    if len(wrong):
        again = local.score(block.rows(wrong))
        cost[wrong] = again.cost
        u0[wrong] = again.u0
    return reference_plan(local.kinematics.limits, block, cost, u0)


def reference_sources(origin: np.ndarray, origins: tuple[str, ...]) -> dict[str, int]:
    labels, counts = np.unique(origin, return_counts=True)
    return {origins[i]: int(c) for i, c in zip(labels, counts, strict=True)}


def assert_same_plan(plan: Plan, expected: Plan) -> None:
    for field in ("u", "u_mpc", "theta_bar", "candidates", "costs"):
        np.testing.assert_array_equal(bits(getattr(plan, field)), bits(getattr(expected, field)))
    np.testing.assert_array_equal(plan.best, expected.best)


# ---------------------------------------------------------------- random problems


def hostile_block(kin: FetchKinematics, planner: Planner, trials: int, seed: int) -> Block:
    """Trials around the carry posture: some θ₀ at a joint limit, samples past the limits
    (clipped onto them), candidates at gimbal lock, a trial with θ₀ its only valid pose."""
    rng = np.random.default_rng(seed)
    limits = kin.limits
    theta0: np.ndarray = np.array(CARRY_POSTURE) + rng.normal(0.0, 0.2, (trials, 8))
    bounded = np.flatnonzero(np.isfinite(limits.theta_lower))
    for i in range(0, trials, 4):  # a bounded joint exactly at one of its limits
        j = rng.choice(bounded)
        theta0[i, j] = limits.theta_upper[j] if i % 8 else limits.theta_lower[j]
    theta0 = limits.clip_theta(theta0)
    noise = rng.uniform(-1.0, 1.0, (trials, planner.config.n_candidates - 1, 8))
    noise[:, 0] = np.sign(noise[:, 0]) * 20.0  # far past every limit: onto them
    candidates = planner.candidate_set(theta0, noise)
    candidates[1::3, 2] = LOCKED  # refused candidates: J* = +inf
    candidates[5, 1:] = LOCKED  # a trial whose only valid pose is θ₀
    traj = trajectory_a(kin.ee_pose(np.zeros(2), np.array(CARRY_POSTURE)))
    r_horizon = np.repeat(traj.poses[None, 40:49], trials, axis=0)
    r_horizon[:, :, :3] += rng.normal(0.0, 0.05, (trials, 1, 3))
    base = rng.normal(0.0, 0.2, (trials, 2))
    config = planner.config
    return Block(config.weights, candidates, base, theta0, r_horizon, DT, ScoreError.CANDIDATE)


# ---------------------------------------------------------------- the tests


def test_clip_command_is_the_numpy_rule_to_the_bit(kin: FetchKinematics) -> None:
    rng = np.random.default_rng(11)
    limits = kin.limits
    hostile = [np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, -0.0, 5e-324, -5e-324]
    theta = rng.uniform(-4.0, 4.0, (20_000, 8))
    u = rng.normal(0.0, 3.0, (20_000, 9))
    for array in (theta, u):
        mask = rng.random(array.shape) < 0.1
        array[mask] = rng.choice(hostile, mask.sum())
    at = rng.random(theta.shape) < 0.05  # at a limit exactly: a rate bound of ±0
    side = np.where(rng.random(theta.shape) < 0.5, limits.theta_lower, limits.theta_upper)
    theta[at & np.isfinite(side)] = side[at & np.isfinite(side)]
    np.testing.assert_array_equal(
        bits(limits.clip_command(u, theta, DT)), bits(reference_clip(limits, u, theta))
    )
    one = limits.clip_command(u[7], theta[7], DT)  # a single command, and θ broadcast
    np.testing.assert_array_equal(bits(one), bits(reference_clip(limits, u[7], theta[7])))
    shared = limits.clip_command(u[:5], theta[0], DT)
    np.testing.assert_array_equal(bits(shared), bits(reference_clip(limits, u[:5], theta[0])))


@pytest.mark.parametrize("sampling", list(Sampling))
def test_candidate_sets_are_clip_and_concatenate(kin: FetchKinematics, sampling: Sampling) -> None:
    config = PlannerConfig(weights=CostWeights.paper(1000, 0.4), sampling=sampling)
    planner = Planner(kin, config)
    rng = np.random.default_rng(12)
    theta0 = kin.limits.clip_theta(np.array(CARRY_POSTURE) + rng.normal(0, 0.5, (50, 8)))
    theta0[::5, 1] = kin.limits.theta_upper[1]
    noise = rng.uniform(-1.0, 1.0, (50, 11, 8))
    offsets: np.ndarray = config.radius_rad * noise
    if sampling is Sampling.NULLSPACE:
        offsets = planner._project_on_null_space(theta0, offsets)
    elif sampling is Sampling.RING:
        offsets = planner.design.offsets(noise, planner._null_space(theta0), np.ones(50))
    expected = reference_candidates(kin.limits, theta0, offsets)
    np.testing.assert_array_equal(bits(planner.candidate_set(theta0, noise)), bits(expected))


def test_local_selection_is_the_reference(kin: FetchKinematics, planner: Planner) -> None:
    local = LocalScorer(kin)
    for seed in range(3):
        block = hostile_block(kin, planner, 40, seed)
        scores = local([block])[0]
        assert np.isinf(scores.costs).any()
        assert np.isfinite(scores.costs[:, 0]).all()
        assert (scores.costs[5, 1:] == np.inf).all()
        plan = planner.select(block, scores, local)
        assert scores.u0 is not None  # scored here
        assert_same_plan(plan, reference_plan(kin.limits, block, scores.costs, scores.u0))
        assert plan.sources == {LOCAL: block.candidates[:, :, 0].size}
        assert plan.best[5] == 0
        assert not plan.faults


#: Trials of the checked blocks: a multiple of the kernel's SIMD width (8), so that the
#: winners' rows fill whole lane blocks and the spot rows after them share none (a block
#: with a near-singular pose takes the kernel's other path, which rounds differently).
CHECKED_TRIALS = 40


@pytest.mark.parametrize("origins", [("w0",), (LOCAL, "w0", "w1"), ("a", "b", "c", "d")])
def test_costs_from_elsewhere_give_the_reference(
    kin: FetchKinematics, planner: Planner, origins: tuple[str, ...]
) -> None:
    """The winners' u*(0) computed here from costs of one or several origins, and each
    origin's count."""
    local = LocalScorer(kin)
    rng = np.random.default_rng(13)
    block = hostile_block(kin, planner, CHECKED_TRIALS, 7)
    here = local([block])[0]
    origin = rng.integers(0, len(origins), here.costs.shape)
    if len(origins) > 3:
        origin[origin == 2] = 3  # an origin that scored nothing is not counted
    elsewhere = BlockScores(here.costs.copy(), None, origin, origins)
    plan = planner.select(block, elsewhere, local)
    no_lie = np.zeros(0, dtype=np.intp)
    assert_same_plan(plan, reference_checked_plan(local, block, here.costs, no_lie))
    assert plan.sources == reference_sources(origin, origins)
    assert list(plan.sources) == [name for name in origins if name in plan.sources]
    assert not plan.faults


class Recorder:
    """A scorer that only records the faults the planner reports."""

    def __init__(self) -> None:
        self.faults: list[str] = []

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]:
        raise AssertionError("not asked to score")

    def fault(self, origin: str, reason: str) -> None:
        self.faults.append(origin)


def test_a_lie_about_winners_is_caught_and_scored_here(
    kin: FetchKinematics, planner: Planner
) -> None:
    local = LocalScorer(kin)
    block = hostile_block(kin, planner, CHECKED_TRIALS, 9)
    here = local([block])[0]
    claimed = here.costs.copy()
    origin = np.zeros(claimed.shape, dtype=np.intp)
    rows = np.arange(2, CHECKED_TRIALS, 6)  # the liar makes its worst candidate of these trials win
    worst = np.argmax(np.where(np.isfinite(claimed), claimed, -np.inf), axis=1)[rows]
    claimed[rows, worst] = claimed[rows].min(axis=1) * 0.5
    origin[rows, worst] = 1
    origin[0, 1] = 2  # a third, honest origin
    recorder = Recorder()
    scores = BlockScores(claimed, None, origin, ("w0", "liar", "w1"))
    plan = planner.select(block, scores, recorder)
    assert_same_plan(plan, reference_checked_plan(local, block, claimed, rows))
    np.testing.assert_array_equal(plan.costs, here.costs)
    assert set(plan.faults) == {"liar"}
    assert set(recorder.faults) == {"liar"}
    expected = reference_sources(origin, scores.origins)
    expected[LOCAL] = len(rows) * claimed.shape[1]  # the lied-about trials, scored again
    assert plan.sources == expected
    assert (scores.costs[rows, worst] < here.costs[rows, worst]).all()  # theirs, untouched
