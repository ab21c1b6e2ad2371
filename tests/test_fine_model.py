"""Tests for dualstage_common.fine_model: eq. 6, its exact ZOH discretisation and its inverse."""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import FineAxisConfig
from dualstage_common import fine_model


def analytic_step(w: float, z: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return position and velocity of eq. 6 for a unit step from rest (textbook forms)."""
    if z < 1.0:
        s = math.sqrt(1.0 - z * z)
        wd = w * s
        env = np.exp(-z * w * t)
        return (1.0 - env * (np.cos(wd * t) + z / s * np.sin(wd * t)),
                env * (w / s) * np.sin(wd * t))
    if z == 1.0:
        return 1.0 - np.exp(-w * t) * (1.0 + w * t), w * w * t * np.exp(-w * t)
    r = math.sqrt(z * z - 1.0)
    s1, s2 = -w * (z - r), -w * (z + r)
    e1, e2 = np.exp(s1 * t), np.exp(s2 * t)
    return 1.0 + (s2 * e1 - s1 * e2) / (s1 - s2), s1 * s2 * (e1 - e2) / (s1 - s2)


@pytest.mark.parametrize('zeta', [0.05, 0.7, 1.0, 2.5])
def test_discrete_step_matches_analytic(zeta):
    axis = FineAxisConfig(omega_radps=2 * math.pi * 80.0, zeta=zeta)
    dt = 1e-3
    a, b = fine_model.discretize(axis, dt)
    x = np.zeros(2)
    traj = []
    for _ in range(200):
        x = a @ x + b * 1.0
        traj.append(x.copy())
    traj = np.array(traj)
    t = dt * np.arange(1, 201)
    pos, vel = analytic_step(axis.omega_radps, zeta, t)
    np.testing.assert_allclose(traj[:, 0], pos, rtol=0, atol=1e-10)
    np.testing.assert_allclose(traj[:, 1], vel, rtol=0, atol=1e-10 * axis.omega_radps)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(w=st.floats(10.0, 5000.0), z=st.floats(0.05, 3.0), dt=st.floats(1e-5, 5e-3))
def test_discrete_step_matches_analytic_property(w, z, dt):
    axis = FineAxisConfig(omega_radps=w, zeta=z)
    a, b = fine_model.discretize(axis, dt)
    n = 25
    x = np.zeros(2)
    for _ in range(n):
        x = a @ x + b
    pos, vel = analytic_step(w, z, np.array([n * dt]))
    assert abs(x[0] - pos[0]) <= 1e-9
    assert abs(x[1] - vel[0]) <= 1e-9 * w


def test_continuous_model_has_unit_dc_gain():
    ac, bc = fine_model.continuous_model(FineAxisConfig())
    dc = -np.linalg.solve(ac, bc)
    np.testing.assert_allclose(dc, [1.0, 0.0], atol=1e-12)


@settings(max_examples=50, deadline=None, derandomize=True)
@given(pos=st.floats(-0.01, 0.01), vel=st.floats(-3.0, 3.0), acc=st.floats(-100.0, 100.0),
       w=st.floats(50.0, 5000.0), z=st.floats(0.1, 2.0))
def test_inverse_command_reproduces_acceleration(pos, vel, acc, w, z):
    axis = FineAxisConfig(omega_radps=w, zeta=z)
    u = fine_model.inverse_command_m(axis, pos, vel, acc)
    assert fine_model.acceleration_mps2(axis, pos, vel, u) == pytest.approx(acc, abs=1e-9)
    ac, bc = fine_model.continuous_model(axis)
    xdot = ac @ np.array([pos, vel]) + bc * u
    assert xdot[1] == pytest.approx(acc, abs=1e-9)


def test_admissible_command_bound_covers_every_admissible_target():
    axis = FineAxisConfig()
    bound = fine_model.admissible_command_bound_m(axis)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(2000):
        y, v, a = rng.uniform(-1, 1, 3) * (axis.stroke_m, axis.v_max_mps, axis.a_max_mps2)
        worst = max(worst, abs(fine_model.inverse_command_m(axis, y, v, a)))
    assert worst <= bound
    corner = fine_model.inverse_command_m(axis, -axis.stroke_m, -axis.v_max_mps,
                                          -axis.a_max_mps2)
    assert abs(corner) == pytest.approx(bound, rel=1e-12)


def test_discretize_rejects_bad_period():
    with pytest.raises(ValueError):
        fine_model.discretize(FineAxisConfig(), 0.0)
