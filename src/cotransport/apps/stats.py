"""Statistics of a sweep's trials: the failures beside the means, and paired tests.

C_total has heavy tails (a few trials that lose the human cost tens of times the median),
so a mean and its t-interval say little on their own: every summary also gives the median,
the 95th percentile and the maximum, and the shares of trials whose EE error ever exceeded
10 and 20 cm (the person at the other end pulled or pushed by that much). Paired
comparisons give the t-interval of the mean difference and the Wilcoxon signed-rank test,
which the tails do not dominate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cotransport.checks import FloatArray

#: EE position errors (m) whose shares of trials are reported: a trial whose error ever
#: exceeds the second is a failure.
ERROR_THRESHOLDS_M = (0.10, 0.20)
#: z of a two-sided 95 % interval (Table I's 1.96·std/√n).
Z95 = 1.96


class Outcome(NamedTuple):
    """C_total and the failures of one entry's trials."""

    n: int
    mean: float
    std: float
    ci95: float  # half-width of the mean's 95 % interval, 1.96·std/√n
    median: float
    p95: float
    max: float
    over_10cm: float  # share of trials whose EE error ever exceeded 10 cm
    over_20cm: float  # the same above 20 cm: the failures
    saturated: float  # share of steps (all trials) at a speed cap or a position limit


def outcome_summary(
    cost: FloatArray, ee_error_max: FloatArray | None = None, saturated: FloatArray | None = None
) -> Outcome:
    """The :class:`Outcome` of trials' C_total (n,), their worst EE errors (n,) (m) and
    their shares of saturated steps (n,); the failure figures are NaN where not given."""
    cost = np.asarray(cost, dtype=np.float64)
    n = len(cost)
    std = float(cost.std(ddof=1)) if n > 1 else 0.0
    error = np.full(n, np.nan) if ee_error_max is None else np.asarray(ee_error_max)
    low, high = ERROR_THRESHOLDS_M
    return Outcome(
        n=n,
        mean=float(cost.mean()),
        std=std,
        ci95=Z95 * std / math.sqrt(n) if n > 1 else 0.0,
        median=float(np.median(cost)),
        p95=float(np.quantile(cost, 0.95)),
        max=float(cost.max()),
        over_10cm=float(np.mean(error > low)) if ee_error_max is not None else math.nan,
        over_20cm=float(np.mean(error > high)) if ee_error_max is not None else math.nan,
        saturated=float(np.mean(saturated)) if saturated is not None else math.nan,
    )


class SignedRank(NamedTuple):
    """The Wilcoxon signed-rank test of paired differences, by its normal approximation."""

    n: int  # non-zero differences
    w_plus: float  # the sum of the ranks of the positive differences
    z: float
    p_value: float  # two-sided


def signed_rank(d: FloatArray) -> SignedRank:
    """The two-sided Wilcoxon signed-rank test of differences ``d`` against a median of 0.

    Zero differences are dropped (Wilcoxon's convention), tied |d| share their mean rank,
    and the variance n(n+1)(2n+1)/24 loses Σ(t³ − t)/48 over the ties' sizes t; no
    continuity correction. With fewer than 10 non-zero differences the approximation is
    rough (the exact test is then the better one)."""
    d = np.asarray(d, dtype=np.float64)
    d = d[d != 0.0]
    n = len(d)
    if n == 0:
        return SignedRank(0, 0.0, 0.0, 1.0)
    magnitude = np.abs(d)
    order = np.argsort(magnitude, kind="mergesort")
    ranks = np.empty(n)
    sorted_mag = magnitude[order]
    # tied magnitudes: every member gets the mean of the ranks they span
    starts = np.flatnonzero(np.concatenate([[True], sorted_mag[1:] != sorted_mag[:-1]]))
    sizes = np.diff(np.concatenate([starts, [n]]))
    mean_rank = starts + (sizes + 1) / 2.0  # ranks from 1
    ranks[order] = np.repeat(mean_rank, sizes)
    w_plus = float(ranks[d > 0].sum())
    mean = n * (n + 1) / 4.0
    var = n * (n + 1) * (2 * n + 1) / 24.0 - float(np.sum(sizes**3 - sizes)) / 48.0
    z = (w_plus - mean) / math.sqrt(var) if var > 0 else 0.0
    return SignedRank(n, w_plus, z, math.erfc(abs(z) / math.sqrt(2.0)))


class PairedTest(NamedTuple):
    """a − b over paired trials: the mean difference's 95 % interval and the signed-rank
    test's p."""

    mean: float
    ci95: float
    median: float
    z: float  # the signed-rank statistic's: below 0 where the differences rank negative
    p_value: float  # Wilcoxon signed-rank, two-sided
    n: int

    @property
    def below(self) -> bool:
        """a significantly below b by the t-interval."""
        return self.mean + self.ci95 < 0

    @property
    def ranks_below(self) -> bool:
        """a below b by the signed-rank test at 5 % (two-sided)."""
        return self.p_value < 0.05 and self.z < 0

    def __str__(self) -> str:
        return f"{self.mean:+.1f} ± {self.ci95:.1f} (p = {self.p_value:.2g})"


def paired_signed_rank(a: FloatArray, b: FloatArray) -> PairedTest:
    """The paired comparison of trials ``a`` and ``b`` (the same humans, trial by trial)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    n = len(d)
    ci = Z95 * float(d.std(ddof=1)) / math.sqrt(n) if n > 1 else math.inf
    test = signed_rank(d)
    return PairedTest(float(d.mean()), ci, float(np.median(d)), test.z, test.p_value, n)
