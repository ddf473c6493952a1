"""stats: Estimate, mean ± sem, the bootstrap over units and the power-law fit against closed forms."""
import math

import numpy as np
import pytest

from nullstress import contacts
from nullstress.errors import InputError
from nullstress.stats import Estimate, PowerLawFit, bootstrap, mean_sem, power_law_fit


def test_mean_sem_closed_form():
    # 1..n: mean (n+1)/2, variance n(n+1)/12, so sem = sqrt((n+1)/12)
    for n in (2, 5, 40):
        e = mean_sem(np.arange(1, n + 1))
        assert e.n == n
        assert e.value == pytest.approx((n + 1) / 2, rel=1e-14)
        assert e.sem == pytest.approx(math.sqrt((n + 1) / 12), rel=1e-13)


def test_mean_sem_drops_missing_and_has_no_error_for_one_unit():
    e = mean_sem([3.0, None, float("nan"), float("inf")])
    assert (e.value, e.n) == (3.0, 1) and math.isnan(e.sem)
    e0 = mean_sem([])
    assert e0.n == 0 and math.isnan(e0.value) and math.isnan(e0.sem)
    with pytest.raises(InputError, match="expected a number"):
        mean_sem(["a"])


def test_estimate_is_frozen_and_formats():
    e = Estimate(1.23456, 0.0123, 7)
    with pytest.raises(AttributeError):
        e.value = 2.0
    assert e.format() == "1.23 ± 0.012" and str(e) == "1.23 ± 0.012"
    assert f"{e:.4g}" == "1.235 ± 0.012"
    assert Estimate(2.0).format() == "2" and Estimate(float("nan"), 1.0).format() == "n/a"
    v, s = e
    assert (v, s) == (1.23456, 0.0123)
    assert e.as_dict() == {"value": 1.23456, "sem": 0.0123, "n": 7}
    assert math.isnan(Estimate(None, None).sem)


def test_bootstrap_of_the_mean_matches_the_plugin_standard_error():
    # The bootstrap sem of a mean converges to s * sqrt((n-1)/n) / sqrt(n) (the plug-in estimate of the
    # population variance); with 4000 resamples its Monte-Carlo error is ~1/sqrt(2*4000) ~ 1.1 %.
    rng = np.random.default_rng(3)
    x = rng.normal(size=30)
    n = len(x)
    b = bootstrap(x, np.mean, n_boot=4000, seed=1)
    plug_in = x.std(ddof=0) / math.sqrt(n)
    assert b.n == n and b.value == pytest.approx(x.mean(), rel=1e-14)
    assert b.sem == pytest.approx(plug_in, rel=0.05)


def test_bootstrap_is_reproducible_and_resamples_whole_units():
    # units are packs, each a list of per-source values of different length: the statistic sees whole packs
    packs = [[1.0, 1.0, 1.0], [2.0], [3.0, 3.0]]
    seen = []

    def pooled_mean(sample):
        seen.append(sample)
        return {"mean": float(np.mean([v for p in sample for v in p])), "packs": float(len(sample))}

    a = bootstrap(packs, pooled_mean, n_boot=50, seed=7)
    b = bootstrap(packs, pooled_mean, n_boot=50, seed=7)
    assert a == b
    assert a["mean"].value == pytest.approx(11 / 6) and a["mean"].n == 3
    assert a["packs"].sem == 0.0  # every resample draws three packs
    assert all(p in packs for s in seen for p in s)


def test_bootstrap_one_unit_has_no_error_and_same_stream_as_a_hand_loop():
    one = bootstrap(np.array([[1.0, 2.0]]), lambda s: float(s.mean()), n_boot=10)
    assert one.value == 1.5 and math.isnan(one.sem)
    # the stream: rng.integers(0, n, n) per resample, as ensemble() always drew it
    x = np.arange(6.0)
    rng = np.random.default_rng(0)
    hand = np.std([x[rng.integers(0, 6, 6)].mean() for _ in range(25)], ddof=1)
    assert bootstrap(x, np.mean, n_boot=25, seed=0).sem == hand
    with pytest.raises(InputError, match="no units"):
        bootstrap([], np.mean)


def test_power_law_fit_exact_data():
    x = np.array([0.01, 0.03, 0.1, 0.3, 1.0])
    fit = power_law_fit(x, 3.0 * x**1.5)
    assert isinstance(fit, PowerLawFit)
    assert fit.A == pytest.approx(3.0, rel=1e-12) and fit.beta == pytest.approx(1.5, rel=1e-12)
    assert fit.chi2 == pytest.approx(0.0, abs=1e-20) and fit.dof == 3
    assert fit.exponent.value == fit.beta and fit.exponent.n == 5
    assert contacts.power_law_fit is power_law_fit  # the old import path still works


def test_power_law_fit_error_bar_closed_form():
    # With absolute log errors s on every point, cov(beta) = s^2 / sum((log x - mean log x)^2)
    x = np.array([1.0, 2.0, 4.0, 8.0])
    y = 2.0 * x**0.5
    fit = power_law_fit(x, y, y_err=0.1 * y)
    lx = np.log(x)
    assert fit.beta_err == pytest.approx(0.1 / math.sqrt(((lx - lx.mean()) ** 2).sum()), rel=1e-12)
