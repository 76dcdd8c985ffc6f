"""Pose selection over short sequences of pose changes (look-ahead), scored with the same J*.

Greedy selection (the paper's) takes the candidate of least J*: the expected cost of the
next H steps if the pose were then held. With the reference known ahead, a pose change now
can prepare one the path needs a few steps later. A sequence θ̄₀, θ̄₁, …, θ̄_{d−1} of pose
changes, one per step, is scored by the stage costs of its first d − 1 steps along the
expected motion, plus the J* of its last pose:

    Σ_{j<d−1} (‖e_j‖²_Q + ‖u_j‖²_R + κ‖θ̄_j − θ_j‖²) + J*(θ̄_{d−1}; e_{d−1}, r(d−1 …))

with e_j the error at θ̄_j (J*'s first term), u_j its u*(0), and θ_{j+1}, the base and so
e_{j+1} from executing the command u_j + (θ̄_j − θ_j)/τ (within the limits) exactly; the
reference ahead is the horizon's, shifted one step at a time (the disturbance's future
increments have mean zero; their cost over the d − 1 extra steps is left out, Σ enters
through each J*). With d = 1 it is greedy.

A beam keeps the ``beam`` best sequences at each step, each extended by a candidate set
drawn around its last pose with the step's own draws; ``beam`` = N^(d−1) is the whole tree.
The first pose of the best sequence is the step's θ̄*.

Each further step is one :class:`~cotransport.numerics.planning.Block` for the scorer (the
pose-worker pool, or this process), so a tree is the kind of load the pool spreads. Costs
from elsewhere only rank: every sequence kept is scored again here (its u*(0) makes the
motion predicted), and a cost that disagrees is reported as a fault, as in
``Planner.select``.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cotransport.checks import FloatArray
from cotransport.numerics.backends import integrate
from cotransport.numerics.pose import pose_error

if TYPE_CHECKING:
    from cotransport.numerics.planning import Block, BlockScores, Planner, Scorer

#: A J* from elsewhere must equal this process's to this (relative), as in Planner.select.
COST_TOLERANCE = 1e-9
#: Who scored in this process (planning.LOCAL).
LOCAL = "local"


def window(r_horizon: FloatArray, start: int, steps: int) -> FloatArray:
    """r(start .. start + steps) of a horizon (trials, L, 6), its last pose held beyond L."""
    rows = np.minimum(np.arange(start, start + steps + 1), r_horizon.shape[1] - 1)
    return r_horizon[:, rows]


class Lookahead:
    """One step's look-ahead for a block of trials: :meth:`next_block` gives the candidates
    to score next (None when done), :meth:`take` their scores; then :attr:`root` is each
    trial's chosen candidate of the step's own set.

    Args:
        planner: The trials' planner (its design gives the depth and the beam).
        block: The step's block (level 0), as :meth:`Planner.block` made it.
        scores: Its scores.
        noise: (trials, N − 1, nq) the step's draws; the further sets reuse them.
        r_horizon: (trials, ≥ H + 1, 6) the reference ahead, H + d − 1 steps for the whole
            sequence (shorter: its last pose is held).
        scorer: Who scores the further sets; told of a cost that disagrees with this
            process's.
    """

    def __init__(
        self,
        planner: Planner,
        block: Block,
        scores: BlockScores,
        noise: FloatArray,
        r_horizon: FloatArray,
        scorer: Scorer,
    ) -> None:
        design = planner.design
        self.planner, self.block, self.noise, self.scorer = planner, block, noise, scorer
        self.r_horizon = r_horizon
        self.faults: dict[str, str] = {}
        self.sources: Counter[str] = Counter()  # who scored the look-ahead's candidates
        self.horizon = block.r_horizon.shape[1] - 1
        k, n = scores.costs.shape
        self.depth, self.level = design.lookahead, 0
        self.width = min(design.beam, n)
        self.scored = 0  # candidates scored by the look-ahead beyond the step's own set
        # the step's own set: keep the best `width` (by J*, as if the sequence ended there)
        ranked = planner.ranking(block.candidates, scores.costs)
        keep = np.argsort(ranked, axis=1, kind="stable")[:, : self.width]  # (k, b)
        self.root: NDArray[np.intp] = keep.copy()
        self.acc: FloatArray = np.zeros(keep.shape)  # stage costs of each sequence so far
        rows, cols = np.repeat(np.arange(k), self.width), keep.reshape(-1)
        self.greedy = ranked.argmin(axis=1)
        self._nodes(
            block.candidates[rows, cols],
            block.base_xy[rows],
            block.theta0[rows],
            scores.costs[rows, cols],
            [scores.origins[i] for i in scores.origin[rows, cols]],
        )

    def _nodes(
        self,
        theta_bar: FloatArray,
        base: FloatArray,
        theta: FloatArray,
        claimed: FloatArray,
        who: list[str],
    ) -> None:
        """The kept sequences' last poses θ̄ (k·b, nq), from states (base, θ), scored here:
        their stage cost added, the state they lead to predicted, the costs ``who`` claimed
        for them checked."""
        planner, block = self.planner, self.block
        k = len(self.acc)
        r = self._window(len(theta_bar) // k)
        own = planner.local.score(
            block._replace(candidates=theta_bar[:, None], base_xy=base, theta0=theta, r_horizon=r)
        )
        self.sources[LOCAL] += len(theta_bar)
        self._check(own.cost[:, 0], claimed, who)
        weights, dt = block.weights, block.dt_s
        e = pose_error(own.ee_pose[:, 0], r[:, 0])
        u0 = own.u0[:, 0]
        delta = theta_bar - theta
        stage = planner.ranking(
            theta_bar,
            np.einsum("ti,ij,tj->t", e, weights.Q, e)
            + np.einsum("ti,ij,tj->t", u0, weights.R, u0)
            + weights.kappa * np.einsum("ti,ti->t", delta, delta),
        )
        self.acc = self.acc + np.where(np.isfinite(own.cost[:, 0]), stage, np.inf).reshape(k, -1)
        u = u0.copy()
        u[:, planner.kinematics.translation_inputs :] += delta / dt  # after [v] or [vx, vy]
        self.base, self.theta, _ = integrate(planner.kinematics, base, theta, u, dt)

    def _check(self, mine: FloatArray, claimed: FloatArray, who: list[str]) -> None:
        with np.errstate(invalid="ignore"):  # inf - inf
            close = np.abs(mine - claimed) <= COST_TOLERANCE * (1.0 + np.abs(mine))
        for i in np.flatnonzero(~((close & np.isfinite(mine)) | (mine == claimed))):
            self.faults[who[i]] = f"J* {claimed[i]!r} where the planner finds {mine[i]!r}"[:200]
            self.scorer.fault(who[i], self.faults[who[i]])

    def _window(self, per_trial: int) -> FloatArray:
        """The horizon of this level's sequences, ``per_trial`` of them per trial."""
        r = window(self.r_horizon, self.level, self.horizon)
        return np.repeat(r, per_trial, axis=0)

    def next_block(self) -> Block | None:
        """The candidate sets around the kept sequences' predicted poses; None when done."""
        if self.level + 1 >= self.depth:
            return None
        self.level += 1
        planner, b = self.planner, self.width
        r = self._window(b)
        noise = np.repeat(self.noise, b, axis=0)
        scale = planner.radius_scale(self.base, self.theta, r)
        candidates = planner.candidate_set(self.theta, noise, scale)
        self._pending = self.block._replace(
            candidates=candidates, base_xy=self.base, theta0=self.theta, r_horizon=r
        )
        return self._pending

    def take(self, scores: BlockScores) -> None:
        """The scores of :meth:`next_block`'s candidates: the best sequences kept."""
        k, b = self.acc.shape
        n = scores.costs.shape[1]
        self.scored += scores.costs.size
        counts = np.bincount(scores.origin.reshape(-1), minlength=len(scores.origins))
        self.sources.update({o: int(c) for o, c in zip(scores.origins, counts, strict=True) if c})
        ranked = self.planner.ranking(self._pending.candidates, scores.costs)
        total = (self.acc[:, :, None] + ranked.reshape(k, b, n)).reshape(k, b * n)
        last = self.level + 1 >= self.depth
        width = 1 if last else min(self.width, b * n)
        keep = np.argsort(total, axis=1, kind="stable")[:, :width]  # (k, width)
        parent, child = keep // n, keep % n
        rows = np.arange(k)[:, None]
        self.root = self.root[rows, parent]
        found = np.isfinite(total[rows, keep][:, 0])
        if last:  # every sequence refused (gimbal lock all along): greedy
            self.root = np.where(found, self.root[:, 0], self.greedy)
            return
        self.acc, self.width = self.acc[rows, parent], width
        flat = (rows * b + parent).reshape(-1)
        pending, cols = self._pending, child.reshape(-1)
        self._nodes(
            pending.candidates[flat, cols],
            pending.base_xy[flat],
            pending.theta0[flat],
            scores.costs[flat, cols],
            [scores.origins[i] for i in scores.origin[flat, cols]],
        )

    @property
    def best(self) -> NDArray[np.intp]:
        """(trials,) the first pose of each trial's best sequence, in the step's own set."""
        return self.root if self.root.ndim == 1 else self.root[:, 0]
