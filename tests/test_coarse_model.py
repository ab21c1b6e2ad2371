"""Tests of the exact zero-order-hold discretisation of eq. 3 (dualstage_common.coarse_model)."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_common.coarse_model import C_OUTPUT, continuous_model, discretize


def analytic_step(axis: CoarseAxisConfig, x0: np.ndarray, u_nm: float, t_s: float) -> np.ndarray:
    """
    Solve J y'' + b y' = L u (eq. 3) in closed form for a constant torque from x0.

    b > 0: v(t) = v_inf + (v0 - v_inf) e^(-t/tau), tau = J/b, v_inf = L u / b, and
    y(t) = y0 + v0 tau (1 - e^(-t/tau)) + v_inf (t - tau (1 - e^(-t/tau))), evaluated without
    cancellation. b = 0: constant acceleration L u / J.
    """
    j, b, gain = axis.inertia_kg, axis.damping_nspm, axis.gain_n_per_nm
    y0, v0 = x0
    if b == 0.0:
        acc = gain * u_nm / j
        return np.array([y0 + v0 * t_s + 0.5 * acc * t_s ** 2, v0 + acc * t_s])
    tau = j / b
    v_inf = gain * u_nm / b
    x = t_s / tau
    rise = -math.expm1(-x)                      # 1 - e^(-t/tau), no cancellation
    # t - tau (1 - e^(-x)) = tau (x - 1 + e^(-x)); its series for small x avoids cancellation
    if x < 0.1:
        excess = tau * sum((-x) ** m / math.factorial(m) for m in range(2, 16))
    else:
        excess = tau * (x - rise)
    return np.array([y0 + v0 * tau * rise + v_inf * excess, v0 + (v_inf - v0) * rise])


axes = st.builds(
    CoarseAxisConfig,
    inertia_kg=st.floats(1.0, 200.0),
    damping_nspm=st.one_of(st.just(0.0), st.floats(0.1, 500.0)),
    gain_n_per_nm=st.floats(10.0, 2000.0))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(axis=axes, dt_s=st.floats(1e-4, 0.1), y0=st.floats(-0.2, 0.2), v0=st.floats(-1.0, 1.0),
       u_nm=st.floats(-1.0, 1.0))
def test_zoh_matches_the_analytic_step_response(axis, dt_s, y0, v0, u_nm):
    a, b = discretize(axis, dt_s)
    x0 = np.array([y0, v0])
    expected = analytic_step(axis, x0, u_nm, dt_s)
    # 1e-12 m / 1e-12 m/s absolute plus 1e-10 relative: expm is accurate to rounding here
    np.testing.assert_allclose(a @ x0 + b * u_nm, expected, rtol=1e-10, atol=1e-12)


def test_default_axis_numbers():
    axis = CoarseAxisConfig()
    a, b = discretize(axis, 0.025)
    decay = math.exp(-axis.damping_nspm / axis.inertia_kg * 0.025)
    np.testing.assert_allclose(a[1, 1], decay, rtol=1e-13)
    assert a[0, 0] == pytest.approx(1.0) and a[1, 0] == pytest.approx(0.0, abs=1e-15)
    # a step of one period from rest: the analytic response to u = 1 N m
    np.testing.assert_allclose(b, analytic_step(axis, np.zeros(2), 1.0, 0.025), rtol=1e-12)


@settings(derandomize=True, max_examples=50, deadline=None)
@given(axis=axes, dt_s=st.floats(1e-3, 0.05))
def test_two_half_steps_make_one_step(axis, dt_s):
    a1, b1 = discretize(axis, dt_s)
    a2, b2 = discretize(axis, 2.0 * dt_s)
    np.testing.assert_allclose(a1 @ a1, a2, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(a1 @ b1 + b1, b2, rtol=1e-10, atol=1e-14)


def test_continuous_model_is_eq_3():
    axis = CoarseAxisConfig(inertia_kg=10.0, damping_nspm=5.0, gain_n_per_nm=100.0)
    ac, bc = continuous_model(axis)
    np.testing.assert_allclose(ac, [[0.0, 1.0], [0.0, -0.5]])
    np.testing.assert_allclose(bc, [0.0, 10.0])
    np.testing.assert_allclose(C_OUTPUT, [1.0, 0.0])


@pytest.mark.parametrize('dt_s', [0.0, -0.01, float('nan')])
def test_discretize_rejects_a_bad_period(dt_s):
    with pytest.raises(ValueError):
        discretize(CoarseAxisConfig(), dt_s)
