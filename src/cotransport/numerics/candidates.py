"""How the candidate set Θ is drawn around θ₀ (Algorithm 1, line 3), and the named designs.

A :class:`CandidateDesign` splits the N − 1 samples of Θ over its :class:`Part` s, each of
one sampling at one radius ρ:

* ``random`` (the paper's): every coordinate of θ₀ moved by U(−ρ, ρ);
* ``nullspace``: the same draws projected on null(J(θ₀)), their norm kept (1.2-2.0 ρ for
  8 coordinates);
* ``ring``: evenly spaced on the circle of radius ρ in null(J(θ₀)), a plane (J is 6 × 8
  of rank 6), turned by a random phase: a ring of k candidates leaves no direction more
  than 180°/k from one of them, whatever the draws.

Greedy selection can change the pose by at most the largest radius per step, so the radius
sets how fast the arm can reconfigure: several rings let it take small steps on a gentle
path and large ones in a sharp turn without a radius tuned per path. The radii may also be
scaled each step by the measured tracking error or by how much the reference turns over the
horizon (:class:`Adapt`). ``lookahead`` > 1 scores short sequences of pose changes instead
of one (numerics/lookahead.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from cotransport.checks import FloatArray, finite_float, positive_int
from cotransport.errors import ParameterError, UnknownNameError


class Sampling(StrEnum):
    """How one part of the candidates is drawn around θ₀."""

    RANDOM = "random"  # paper: every coordinate of θ₀ moved by U(−ρ, ρ)
    NULLSPACE = "nullspace"  # the same draws projected on null(J(θ₀)), norm kept
    RING = "ring"  # evenly spaced on the circle of radius ρ in null(J(θ₀))

    @classmethod
    def parse(cls, name: str) -> Sampling:
        try:
            return cls(name)
        except ValueError:
            raise UnknownNameError("sampling", name, [v.value for v in cls]) from None


class Adapt(StrEnum):
    """What scales a design's radii at each step (the factor lies in [1, ``max_scale``])."""

    NONE = "none"
    ERROR = "error"  # the measured EE position error ‖f(θ₀) − r(0)‖, in units of `error_m`
    TURN = "turn"  # the reference's turn over the horizon, in units of `turn_rad`

    @classmethod
    def parse(cls, name: str) -> Adapt:
        try:
            return cls(name)
        except ValueError:
            raise UnknownNameError("adapt", name, [v.value for v in cls]) from None


@dataclass(frozen=True)
class Part:
    """A share of the candidates, drawn by ``sampling`` at radius ``radius_rad`` (rad)."""

    sampling: Sampling
    radius_rad: float
    weight: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "sampling", Sampling.parse(self.sampling))
        finite_float(self.radius_rad, "radius_rad", minimum=0.0)
        finite_float(self.weight, "weight", minimum=0.0, strict=True)


@dataclass(frozen=True)
class CandidateDesign:
    """How Θ is drawn and how its best pose is chosen.

    Attributes:
        parts: The samplings the N − 1 samples are spread over, by weight.
        adapt: What scales every radius at each step (``none``: nothing).
        error_m: With ``adapt = error``: the error (m) at which the radii are as given;
            twice it doubles them.
        turn_rad: With ``adapt = turn``: the turn of the reference over the horizon (rad)
            at which the radii are doubled.
        max_scale: The largest factor ``adapt`` applies.
        margin_rad: No candidate takes a joint deeper into this band inside its position
            limits than θ₀ already is (rad; 0: the limits themselves). J* does not see the
            limits, so a pose optimization free to follow it wanders the arm into them.
        limit_weight: Candidates are ranked by J* + limit_weight·Σ_j (depth_j / margin)²,
            depth_j how far joint j is inside the margin's band (0: J* alone, the paper's).
        lookahead: Steps of a scored sequence of pose changes (1: greedy, the paper's).
        beam: Sequences kept at each further step of the look-ahead.
    """

    parts: tuple[Part, ...]
    adapt: Adapt = Adapt.NONE
    error_m: float = 0.02
    turn_rad: float = 0.5
    max_scale: float = 4.0
    margin_rad: float = 0.0
    limit_weight: float = 0.0
    lookahead: int = 1
    beam: int = 4

    def __post_init__(self) -> None:
        if not self.parts or not all(isinstance(p, Part) for p in self.parts):
            raise ParameterError("parts", "one Part or more", repr(self.parts))
        object.__setattr__(self, "parts", tuple(self.parts))
        object.__setattr__(self, "adapt", Adapt.parse(self.adapt))
        finite_float(self.error_m, "error_m", minimum=0.0, strict=True)
        finite_float(self.turn_rad, "turn_rad", minimum=0.0, strict=True)
        finite_float(self.max_scale, "max_scale", minimum=1.0)
        finite_float(self.margin_rad, "margin_rad", minimum=0.0)
        finite_float(self.limit_weight, "limit_weight", minimum=0.0)
        if self.limit_weight and not self.margin_rad:
            raise ParameterError("margin_rad", "a margin for limit_weight to act in", "0")
        positive_int(self.lookahead, "lookahead")
        positive_int(self.beam, "beam")

    @classmethod
    def single(cls, sampling: Sampling, radius_rad: float) -> CandidateDesign:
        """One sampling at one radius, greedy: the designs before there were several."""
        return cls((Part(sampling, radius_rad),))

    @property
    def legacy(self) -> Sampling | None:
        """The sampling of a one-part, fixed-radius random or null-space design (drawn as
        they always were, to the bit), else None."""
        (part, *more) = self.parts
        plain = (
            not more
            and self.adapt is Adapt.NONE
            and not self.margin_rad
            and part.sampling is not Sampling.RING
        )
        return part.sampling if plain else None

    @property
    def needs_null_space(self) -> bool:
        return any(p.sampling is not Sampling.RANDOM for p in self.parts)

    def counts(self, samples: int) -> list[int]:
        """How many of ``samples`` each part draws: the weights' shares, rounded so that
        they add up."""
        weights = np.array([p.weight for p in self.parts])
        edges = np.round(np.cumsum(weights) / weights.sum() * samples).astype(int)
        return np.diff(np.concatenate([[0], edges])).tolist()

    def scale(self, error_m: FloatArray, turn_rad: FloatArray) -> FloatArray:
        """The factor (trials,) of every radius, from each trial's measured EE position
        error (m) and the reference's turn over the horizon (rad)."""
        if self.adapt is Adapt.ERROR:
            factor = error_m / self.error_m
        elif self.adapt is Adapt.TURN:
            factor = 1.0 + turn_rad / self.turn_rad
        else:
            return np.ones_like(error_m)
        return np.clip(factor, 1.0, self.max_scale)

    def limit_cost(self, theta: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
        """The ranking's charge (...,) for poses θ (..., nq) inside the margin's band."""
        if not self.limit_weight:
            return np.zeros(theta.shape[:-1])
        room = np.minimum(theta - lower, upper - theta)  # +inf for unbounded joints
        depth = np.clip(1.0 - room / self.margin_rad, 0.0, None)
        return self.limit_weight * np.einsum("...i,...i->...", depth, depth)

    def offsets(self, noise: FloatArray, null: FloatArray | None, scale: FloatArray) -> FloatArray:
        """The samples' offsets from θ₀ (trials, N − 1, nq).

        Args:
            noise: (trials, N − 1, nq) uniform draws in [−1, 1].
            null: (trials, 2, nq) orthonormal rows spanning null(J(θ₀)), or None if no part
                needs them.
            scale: (trials,) the factor of every radius.
        """
        out = np.empty_like(noise)
        start = 0
        for part, count in zip(self.parts, self.counts(noise.shape[1]), strict=True):
            rows = slice(start, start + count)
            radius = part.radius_rad * scale[:, None, None]
            draws = noise[:, rows]
            if part.sampling is Sampling.RANDOM:
                out[:, rows] = radius * draws
            elif part.sampling is Sampling.NULLSPACE:
                assert null is not None
                out[:, rows] = project_on_null_space(null, radius * draws)
            elif count:
                assert null is not None
                out[:, rows] = radius * ring(null, draws[:, 0], count)
            start += count
        return out


def null_space(J: FloatArray) -> FloatArray:
    """(trials, nq − 6, nq) orthonormal rows spanning the null space of J (trials, 6, nq)."""
    return np.linalg.svd(J)[2][:, J.shape[1] :, :]


def _norms(x: FloatArray) -> FloatArray:
    """‖x‖ over the last axis, (..., 1): np.linalg.norm's very sum, without its dispatch."""
    return np.sqrt(np.add.reduce(x * x, axis=-1, keepdims=True))


def project_on_null_space(null: FloatArray, offsets: FloatArray) -> FloatArray:
    """Each offset (trials, n, nq) turned into the span of ``null``, its norm kept."""
    projected = np.einsum("tki,tni->tnk", null, offsets) @ null  # (trials, n, nq)
    scale = _norms(offsets) / np.maximum(_norms(projected), 1e-300)
    return projected * scale


def ring(null: FloatArray, phase_draw: FloatArray, count: int) -> FloatArray:
    """``count`` unit offsets (trials, count, nq) evenly spaced on the circle of the first
    two rows of ``null``, starting at the direction of ``phase_draw`` (trials, nq)
    projected on it."""
    plane = null[:, :2]  # (trials, 2, nq)
    coords = np.einsum("tki,ti->tk", plane, phase_draw)
    phase = np.arctan2(coords[:, 1], coords[:, 0])
    angles = phase[:, None] + 2 * np.pi * np.arange(count) / count  # (trials, count)
    return np.einsum("tc,ti->tci", np.cos(angles), plane[:, 0]) + np.einsum(
        "tc,ti->tci", np.sin(angles), plane[:, 1]
    )


def reference_turn(r_horizon: FloatArray) -> FloatArray:
    """How much the reference turns over the horizon (trials,) (rad): the angle between its
    first and its last planar step, or its yaw change if larger (a turn on the spot)."""
    first = r_horizon[:, 1, :2] - r_horizon[:, 0, :2]
    last = r_horizon[:, -1, :2] - r_horizon[:, -2, :2]
    cross = first[:, 0] * last[:, 1] - first[:, 1] * last[:, 0]
    heading = np.abs(np.arctan2(cross, np.einsum("ti,ti->t", first, last)))
    yaw = np.abs((r_horizon[:, -1, 5] - r_horizon[:, 0, 5] + np.pi) % (2 * np.pi) - np.pi)
    return np.maximum(np.nan_to_num(heading), yaw)


class DesignName(StrEnum):
    """The named candidate designs (``RunSpec.design``)."""

    PAPER = "paper"  # the paper's: 11 random draws, ρ = 0.05, greedy (Table I)
    NULLSPACE = "nullspace"  # null-space draws, ρ = 0.02: the default until `guarded`
    RINGS = "rings"  # rings at 0.01, 0.02, 0.05 and 0.1 rad in the null space
    GUARDED = "guarded"  # the rings, kept and ranked away from the position limits
    LOOKAHEAD = "lookahead"  # guarded, over sequences of 3 pose changes, a beam of 4


# chosen on the tuning family among 21 greedy designs, judged on the held-out one
_GUARDED = CandidateDesign(
    tuple(Part(Sampling.RING, r) for r in (0.01, 0.02, 0.05, 0.1)),
    margin_rad=1.0,
    limit_weight=3.0,
)
#: The named designs, measured in docs/results.md ("Candidate designs").
DESIGNS: dict[DesignName, CandidateDesign] = {
    DesignName.PAPER: CandidateDesign.single(Sampling.RANDOM, 0.05),
    DesignName.NULLSPACE: CandidateDesign.single(Sampling.NULLSPACE, 0.02),
    DesignName.RINGS: CandidateDesign(
        tuple(Part(Sampling.RING, r) for r in (0.01, 0.02, 0.05, 0.1))
    ),
    DesignName.GUARDED: _GUARDED,
    # the held-out family's best ("look3x4:guarded"): 108 candidates scored a step, not 12
    DesignName.LOOKAHEAD: replace(_GUARDED, lookahead=3, beam=4),
}
#: What each named design is, as the run specification's docs say it.
DESIGN_DOCS: dict[DesignName, str] = {
    DesignName.PAPER: "the paper's, every coordinate of θ₀ ± U(−ρ, ρ) with ρ = 0.05, greedy",
    DesignName.NULLSPACE: "the draws turned into the null space of J(θ₀) (a candidate keeps "
    "the EE where it is), ρ = 0.02, greedy",
    DesignName.RINGS: "rings of candidates at 0.01, 0.02, 0.05 and 0.1 rad in the null "
    "space of J(θ₀), greedy",
    DesignName.GUARDED: "the rings, no candidate deeper than θ₀ into the band of 1 rad "
    "inside a joint's position limits, ranked by J* + 3·Σ(depth/1 rad)² over that band, "
    "greedy",
    DesignName.LOOKAHEAD: "guarded's candidates scored over sequences of 3 pose changes (the "
    "4 best kept at each), the first change of the best sequence taken",
}
#: The design of a run that names none (docs/results.md, "Candidate designs").
DEFAULT_DESIGN = DesignName.GUARDED
