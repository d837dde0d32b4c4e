"""torchrl_fpo.reporting.statistics: the IQM, the probability of improvement and their bootstrap intervals, against hand
computations and an exact enumeration of the bootstrap distribution on tiny tables."""

import itertools

import numpy as np
import pytest

from torchrl_fpo.reporting.statistics import (
    Estimate,
    improvement_estimate,
    iqm,
    iqm_estimate,
    median_estimate,
    probability_of_improvement,
    verdict,
)

X = [1.0, 2.0, 3.0, 4.0, 10.0]
Y = [0.0, 1.0, 2.0, 2.0, 3.0]


def test_the_iqm_by_hand():
    assert iqm(X) == 3.0  # five values: one cut from each end, the mean of 2, 3, 4
    assert iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]) == 4.5  # eight: two cut from each end, mean of 3..6
    assert iqm([1.0, 2.0, 9.0]) == 4.0  # fewer than four: nothing cut


def test_the_probability_of_improvement_by_hand():
    # pairs (x, y) with x > y, ties one half: x=1: 1 + ½, x=2: 2 + 2·½, x=3: 4 + ½, x=4: 5, x=10: 5 -> 19 of 25
    assert probability_of_improvement(X, Y) == pytest.approx(19 / 25)
    assert probability_of_improvement(Y, X) == pytest.approx(6 / 25)  # P(X > Y) + P(Y > X) = 1 with ties halved
    assert probability_of_improvement([1.0], [1.0]) == 0.5


def _exact_percentiles(values, statistic, q=(2.5, 97.5)):
    """The bootstrap distribution of ``statistic`` over every one of the n^n equally likely resamples."""
    stats_ = [statistic(np.array(r)) for r in itertools.product(values, repeat=len(values))]
    return np.percentile(stats_, q)


@pytest.mark.parametrize("statistic,estimate", [(iqm, iqm_estimate), (np.median, median_estimate)])
def test_the_bootstrap_interval_matches_the_exact_bootstrap_distribution(statistic, estimate):
    values = [0.0, 1.0, 3.0, 7.0, 8.0]  # 5^5 = 3125 resamples, each atom 1/3125 of the mass
    low, high = _exact_percentiles(values, statistic)
    e = estimate(values)
    assert e.value == pytest.approx(float(statistic(np.array(values))))
    assert e.low == pytest.approx(low, abs=0.25) and e.high == pytest.approx(high, abs=0.25)
    assert e.low <= e.value <= e.high


def test_the_improvement_interval_matches_the_exact_two_sample_bootstrap():
    x, y = [1.0, 4.0, 6.0, 9.0], [0.0, 2.0, 5.0]
    dist = [
        probability_of_improvement(rx, ry)
        for rx in itertools.product(x, repeat=4)
        for ry in itertools.product(y, repeat=3)
    ]
    low, high = np.percentile(dist, [2.5, 97.5])
    e = improvement_estimate(x, y)
    assert e.value == pytest.approx(9 / 12)
    assert e.low == pytest.approx(low, abs=0.03) and e.high == pytest.approx(high, abs=0.03)


def test_intervals_are_seeded_and_degenerate_samples_have_no_width():
    assert iqm_estimate(X, seed=3) == iqm_estimate(X, seed=3)
    assert iqm_estimate([2.0, 2.0, 2.0]) == Estimate(2.0, 2.0, 2.0)
    assert improvement_estimate([5.0], [1.0]) == Estimate(1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="at least one value"):
        iqm_estimate([])
    with pytest.raises(ValueError, match="must be finite"):
        iqm_estimate([1.0, float("nan")])


def test_the_verdict_reads_the_intervals_not_the_points():
    above, across, below = Estimate(0.9, 0.7, 1.0), Estimate(0.8, 0.45, 1.0), Estimate(0.2, 0.0, 0.4)
    assert verdict({"a": above, "b": above}) == "supported"
    assert verdict({"a": above, "b": across}) == "undecided"  # the point is above 0.5, its interval is not
    assert verdict({"a": above, "b": below}) == "contradicted"
    # fewer than three runs of the reference or of a baseline: no verdict, whatever the intervals say
    assert verdict({"a": above, "b": above}, {"ref": 3, "a": 3, "b": 2}) == "too few runs"
    assert verdict({"a": above, "b": below}, {"ref": 1, "a": 5, "b": 5}) == "too few runs"
    assert verdict({"a": above, "b": above}, {"ref": 3, "a": 3, "b": 3}) == "supported"
    assert Estimate(0.76, 0.42, 1.0).format(2) == "0.76 [0.42, 1.00]"


def test_a_method_of_one_run_beside_one_of_several_is_held_while_the_other_is_resampled():
    from torchrl_fpo.reporting.statistics import compare_methods, improvement_estimate

    est = improvement_estimate([1.0, 2.0], [1.5])  # resamples of {1, 2} against 1.5: P is 0, 0.5 or 1
    assert (est.value, est.low, est.high) == (0.5, 0.0, 1.0)
    assert improvement_estimate([1.5], [1.0, 2.0]).value == 0.5
    out = compare_methods({"fpo_ucb_s": [1.0, 2.0, 3.0], "naive": [0.5]})
    assert out["methods"]["naive"]["improvement"].low == 1.0  # every resample of FPO's runs is above 0.5
    assert out["verdict"] == "too few runs"
