"""The sweep statistics: the signed-rank test against scipy and a hand count, the failure shares."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from cotransport.apps.stats import outcome_summary, paired_signed_rank, signed_rank


def test_signed_rank_by_hand() -> None:
    # |d| = 1, 2, 2, 3 (the 2s tied: rank 2.5 each), 0 dropped; positive: 1, 3 -> W+ = 1 + 4
    test = signed_rank(np.array([1.0, -2.0, 2.0 * -1, 3.0, 0.0]))
    assert (test.n, test.w_plus) == (4, 5.0)
    var = 4 * 5 * 9 / 24 - (2**3 - 2) / 48  # the tie of two
    assert test.z == pytest.approx((5.0 - 5.0) / math.sqrt(var))
    assert test.p_value == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(6))
def test_signed_rank_is_scipys_normal_approximation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(12, 200))
    d = rng.standard_t(2, n) + rng.uniform(-0.5, 0.5)
    if seed % 2:  # ties and zeros, as rounded costs have
        d = np.round(d, 1)
    ours = signed_rank(d)
    theirs = scipy_stats.wilcoxon(d, zero_method="wilcox", correction=False, method="approx")
    assert ours.p_value == pytest.approx(theirs.pvalue, rel=1e-9, abs=1e-300)
    nonzero = d[d != 0]
    ranks = scipy_stats.rankdata(np.abs(nonzero))
    assert ours.w_plus == pytest.approx(ranks[nonzero > 0].sum())
    assert min(ours.w_plus, ours.n * (ours.n + 1) / 2 - ours.w_plus) == pytest.approx(
        theirs.statistic
    )


def test_no_differences_are_no_evidence() -> None:
    assert signed_rank(np.zeros(10)).p_value == 1.0
    same = paired_signed_rank(np.arange(5.0), np.arange(5.0))
    assert (same.mean, same.p_value) == (0.0, 1.0)


def test_a_shift_is_found_where_the_tails_hide_it() -> None:
    rng = np.random.default_rng(3)
    b = rng.lognormal(7, 0.3, 100)
    a = b * 0.95  # 5 % better in every trial ...
    a[7] = b[7] * 40  # ... but one trial lost the human
    test = paired_signed_rank(a, b)
    assert not test.below  # the t-interval is wide
    assert test.ranks_below
    assert test.p_value < 1e-10
    assert test.median < 0


def test_outcome_shares_and_tails() -> None:
    cost = np.arange(1.0, 101.0)
    error = np.where(np.arange(100) < 7, 0.25, 0.05)
    error[7:10] = 0.15
    out = outcome_summary(cost, error, np.full(100, 0.02))
    assert (out.n, out.median, out.max) == (100, 50.5, 100.0)
    assert out.p95 == pytest.approx(np.percentile(cost, 95))
    assert (out.over_10cm, out.over_20cm) == (0.10, 0.07)
    assert out.saturated == pytest.approx(0.02)
    assert out.ci95 == pytest.approx(1.96 * cost.std(ddof=1) / 10)
    assert math.isnan(outcome_summary(cost).over_20cm)
