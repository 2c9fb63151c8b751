"""graphloc.diagnostics: the NIS statistics, their warnings and the tune hint, on hand-made
statistics of either estimator family's summary."""

from __future__ import annotations

import json
import math

import pytest

from graphloc.diagnostics import (
    CHI2_95,
    MIN_COUNT,
    TUNE_FACTOR,
    NisStats,
    sensor_innovations,
    tune_hints,
)


def stats(dof: int, mean: float, count: int = 40) -> NisStats:
    return NisStats(dof, count, mean * count)


def chi2_cdf(x: float, k: int) -> float:
    """The chi-square CDF in closed form: F(x; 1) = erf(sqrt(x/2)), F(x; 2) = 1 - exp(-x/2),
    F(x; k+2) = F(x; k) - (x/2)^(k/2) exp(-x/2) / Gamma(k/2 + 1)."""
    f = math.erf(math.sqrt(x / 2)) if k % 2 else 1.0 - math.exp(-x / 2)
    for j in range(2 - k % 2, k - 1, 2):
        f -= math.exp((j / 2) * math.log(x / 2) - x / 2 - math.lgamma(j / 2 + 1))
    return f


def test_the_issues_example_reads_as_it_says():
    # 12.1 against 3: a ratio of 4.03, the covariance four times too small.
    assert stats(3, 12.1).tune("gnss0") == (
        "gnss0: NIS mean 12.1 vs 3 expected — its covariance looks ~4.0x too small "
        "(multiply it by ~4.0)")


def test_a_covariance_too_large_is_told_to_shrink():
    # NIS mean 0.5 over 2 dof: the innovations are a quarter of what the covariance says.
    hint = stats(2, 0.5).tune("gps")
    assert hint == ("gps: NIS mean 0.5 vs 2 expected — its covariance looks ~4.0x too large "
                    "(multiply it by ~0.25)")


@pytest.mark.parametrize("ratio", [1.0, 1.9, TUNE_FACTOR, 1 / TUNE_FACTOR, 0.55])
def test_no_hint_within_a_factor_of_two(ratio):
    assert stats(3, 3 * ratio).tune("gps") is None


def test_no_hint_from_too_few_fixes():
    assert stats(2, 20.0, count=MIN_COUNT - 1).tune("gps") is None
    assert stats(2, 20.0, count=MIN_COUNT).tune("gps") is not None
    assert NisStats(0, 100, 50.0).tune("gps") is None  # nothing measured: no dof


def test_the_factor_is_the_mean_over_the_dof_of_the_samples_added():
    st = NisStats(2)
    for nis in [1.0, 5.9, 6.0, 100.0] * 10:  # mean 28.225
        st.add(nis)
    assert st.count == 40
    assert st.ratio == pytest.approx(28.225 / 2)
    assert "~14.1x too small (multiply it by ~14.1)" in st.tune("gps")
    # 1 and 5.9 lie under chi2(2)'s 95% bound of 5.99, 6 and 100 over it.
    assert st.to_dict()["in_95"] == pytest.approx(0.5)


def test_one_sample_bounds_are_the_95_percent_quantiles():
    for dof, bound in CHI2_95.items():
        assert chi2_cdf(bound, dof) == pytest.approx(0.95, abs=1e-12), dof
    assert CHI2_95[2] == pytest.approx(-2 * math.log(0.05))  # exponential, mean 2
    assert CHI2_95[1] == pytest.approx(1.959963984540054**2)  # a normal's 97.5% point


@pytest.mark.parametrize(("dof", "chance"), [(1, 0.012), (2, 1e-3), (3, 1e-3)])
def test_a_factor_of_two_is_rarely_noise_at_the_minimum_count(dof, chance):
    # The claim beside MIN_COUNT: the mean of MIN_COUNT consistent samples, chi2(n dof) / n,
    # falls under half or over twice its dof with at most this chance.
    k, n = MIN_COUNT * dof, MIN_COUNT
    outside = chi2_cdf(dof / TUNE_FACTOR * n, k) + 1 - chi2_cdf(dof * TUNE_FACTOR * n, k)
    assert outside < chance


def test_to_dict_carries_the_hint_and_survives_json():
    st = stats(3, 12.1)
    d = json.loads(json.dumps(st.to_dict()))
    assert d["tune"] == st.tune()
    assert d["ratio"] == pytest.approx(12.1 / 3)
    back = NisStats.from_dict(d)
    assert (back.dof, back.count) == (3, 40) and back.mean == pytest.approx(12.1)
    assert back.tune("gnss0") == st.tune("gnss0")


def test_hints_from_either_familys_summary():
    # Both keep NIS under "sensors.<name>.innovations" (graphloc.counts); a summary without
    # the newer NisStats keys (count, nis_mean, expected only) still gives its hint.
    graph = {"sensors": {"gnss0": {"innovations": stats(2, 0.5).to_dict()},
                         "gnss1": {"innovations": stats(2, 2.1).to_dict()}}}
    ekf = {"sensors": {"gps": {"messages": 40, "innovations": {"count": 40, "nis_mean": 9.0,
                                                               "expected": 3}},
                       "imu": {"messages": 4000}}}
    assert set(sensor_innovations(graph)) == {"gnss0", "gnss1"}
    assert set(sensor_innovations(ekf)) == {"gps"}
    assert tune_hints(graph) == [stats(2, 0.5).tune("gnss0")]
    assert tune_hints(ekf) == ["gps: NIS mean 9 vs 3 expected — its covariance looks ~3.0x "
                               "too small (multiply it by ~3.0)"]
    assert tune_hints({}) == []
