"""The likelihood search of ``phasefusion.likelihood`` on known curves (the filter replaced by them)."""

import types

import numpy as np
import pytest

import phasefusion.kalman_baseline.fast
from phasefusion.likelihood import LIKELIHOOD_XATOL, likelihood_search

START = 0.01
SPAN = (100.0, 30.0)  # the range searched: START / 100 to START · 30


def _search(monkeypatch, curve, start=START, span=SPAN):
    """likelihood_search with the filter's -2 log L replaced by curve(value)."""
    calls = []

    def fake_filter(value, inputs, covariance):
        calls.append(value)
        return types.SimpleNamespace(neg2_log_likelihood=curve(value))

    monkeypatch.setattr(phasefusion.kalman_baseline.fast, "forward_filter_fast", fake_filter)
    return likelihood_search(None, None, lambda model, value: value, start, *span), calls


@pytest.mark.parametrize("factor", [0.05, 3.0, 20.0])
def test_the_maximum_inside_the_range_is_found_to_the_tolerance(monkeypatch, factor):
    best = START * factor
    search, calls = _search(monkeypatch, lambda v: 40.0 * np.log(v / best) ** 2 - 1e5)
    assert abs(np.log(search.chosen / best)) < LIKELIHOOD_XATOL
    assert not search.at_bound
    assert search.start == pytest.approx(START, rel=1e-15) and calls[0] == search.start  # the start is tried
    assert list(search.values) == sorted(calls) and search.neg2_log_likelihood.min() == pytest.approx(-1e5)


def test_a_maximum_beyond_the_range_is_said_to_be_unresolved(monkeypatch):
    search, _ = _search(monkeypatch, lambda v: -np.log(v))  # still rising at the upper end
    assert search.at_bound
    assert np.log(START * SPAN[1] / search.chosen) < LIKELIHOOD_XATOL


def test_the_start_is_kept_where_nothing_beats_it(monkeypatch):
    search, _ = _search(monkeypatch, lambda v: 0.0 if v == pytest.approx(START, rel=1e-12) else 1.0)
    assert search.chosen == search.start
    assert not search.at_bound


def test_values_where_the_filter_fails_are_never_the_maximum(monkeypatch):
    best = START * 0.2
    search, _ = _search(monkeypatch, lambda v: np.nan if v > START else 40.0 * np.log(v / best) ** 2)
    assert abs(np.log(search.chosen / best)) < LIKELIHOOD_XATOL
    assert np.isinf(search.neg2_log_likelihood[search.values > START]).all()


def test_a_likelihood_not_finite_anywhere_is_an_error(monkeypatch):
    with pytest.raises(ValueError, match="not finite for any value from 0.0001 to 0.3"):
        _search(monkeypatch, lambda v: np.nan)
