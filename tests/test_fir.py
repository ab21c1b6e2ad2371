"""Tests of the eq. 10 FIR: unit DC gain, symmetric taps, zero phase."""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_governor.fir import filter_at, filter_valid, fir_taps


@pytest.mark.parametrize('n_fir', [1, 2, 25, 250, 1000])
def test_taps_have_unit_dc_gain_and_are_symmetric(n_fir):
    h = fir_taps(n_fir)
    assert h.shape == (2 * n_fir + 1,)
    assert math.isclose(h.sum(), 1.0, rel_tol=0.0, abs_tol=1e-14)
    np.testing.assert_array_equal(h, h[::-1])
    assert np.all(h >= 0.0)


def test_taps_follow_the_cosine_window_of_eq_10():
    n_fir = 40
    h = fir_taps(n_fir)
    n = np.arange(-n_fir, n_fir + 1)
    printed = 4 * n_fir / math.pi * np.cos(n * math.pi / (2 * n_fir))   # eq. 10 as printed
    # Same shape as printed, rescaled: the printed DC gain is about (4 N_fir / pi)^2.
    np.testing.assert_allclose(h / h[n_fir], printed / printed[n_fir], rtol=1e-12,
                               atol=1e-15)
    assert printed.sum() == pytest.approx((4 * n_fir / math.pi) ** 2, rel=1e-3)


def test_constant_passes_unchanged():
    h = fir_taps(100)
    ref = np.full(500, 0.137)
    np.testing.assert_allclose(filter_valid(ref, h), 0.137, rtol=0.0, atol=1e-14)


def test_ramp_passes_unchanged_away_from_the_ends():
    n_fir = 60
    h = fir_taps(n_fir)
    i = np.arange(400)
    ref = 0.01 + 2.5e-4 * i
    out = filter_valid(ref, h)
    np.testing.assert_allclose(out, ref[n_fir:-n_fir], rtol=0.0, atol=1e-13)
    # Near the ends the window is cut short: filter_at refuses instead of guessing.
    with pytest.raises(ValueError):
        filter_at(ref, h, n_fir - 1)


def test_filter_at_is_the_sum_of_eq_10():
    rng = np.random.default_rng(3)
    n_fir = 7
    h = fir_taps(n_fir)
    ref = rng.normal(size=(40, 2))
    centre = 20
    direct = sum(h[n + n_fir] * ref[centre - n] for n in range(-n_fir, n_fir + 1))
    np.testing.assert_allclose(filter_at(ref, h, centre), direct, rtol=0.0, atol=1e-14)
    np.testing.assert_allclose(filter_valid(ref, h)[centre - n_fir], direct, rtol=0.0,
                               atol=1e-14)


def test_a_step_is_smoothed_not_passed():
    h = fir_taps(50)
    ref = np.r_[np.zeros(200), np.ones(200)]
    out = filter_valid(ref, h)
    assert np.all(np.diff(out) >= -1e-15)               # monotone: the taps are non-negative
    assert 0.4 < out[200 - 50] < 0.6                    # half way at the step


@pytest.mark.parametrize('bad', [0, -3, 2.5, True])
def test_bad_half_window_is_refused(bad):
    with pytest.raises(ValueError):
        fir_taps(bad)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(n_fir=st.integers(1, 400), offset=st.floats(-0.25, 0.25), slope=st.floats(-3e-3, 3e-3))
def test_any_ramp_passes_unchanged(n_fir, offset, slope):
    h = fir_taps(n_fir)
    i = np.arange(2 * n_fir + 11)
    ref = offset + slope * i
    np.testing.assert_allclose(filter_valid(ref, h), ref[n_fir:-n_fir], rtol=0.0,
                               atol=1e-12)
