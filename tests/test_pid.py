"""Tests for dualstage_fine.pid: PID + feedforward tracking, saturation, anti-windup."""

import dataclasses

from budget import examples
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import AxisPair, CoarseAxisConfig, TimingConfig
from dualstage_common.plant_config import FineAxisConfig, PlantConfig
from dualstage_fine.config import FinePidConfig
from dualstage_common.fine_model import admissible_command_bound_m
from dualstage_fine.pid import DualFineController, FineController
from dualstage_sim.plants import FinePlant

TF_S = 1e-3
AXIS = FineAxisConfig()


def simulate(cfg, target, n, plant_axis=AXIS, x0=(0.0, 0.0), blocked_ticks=0):
    """Run controller and plant for n ticks; return errors after each tick and commands."""
    ctrl = FineController(AXIS, TF_S, cfg)
    plant = FinePlant(plant_axis, TF_S)
    plant.reset(*x0)
    errors, commands = [], []
    for i in range(n):
        pos, vel, acc = target(i * TF_S)
        if i < blocked_ticks:
            measured = 0.0            # a blocked stage: stays at 0 whatever the command
        else:
            if i == blocked_ticks and blocked_ticks:
                plant.reset(0.0, 0.0)
            measured = plant.pos_m
        u = ctrl.step(pos, vel, acc, measured)
        commands.append(u)
        plant.advance(u)
        errors.append(target((i + 1) * TF_S)[0] - plant.pos_m)
    return np.array(errors), np.array(commands), ctrl


def bang_bang(t, a=80.0, t_acc=0.01):
    """Admissible there-and-back profile: +a, -a for 2 t_acc, +a; rest at 0 from 4 t_acc."""
    if t < t_acc:
        return a * t * t / 2, a * t, a
    if t < 3 * t_acc:
        s = t - t_acc
        return a * t_acc ** 2 / 2 + a * t_acc * s - a * s * s / 2, a * t_acc - a * s, -a
    if t < 4 * t_acc:
        s = t - 3 * t_acc
        return a * t_acc ** 2 / 2 - a * t_acc * s + a * s * s / 2, -a * t_acc + a * s, a
    return 0.0, 0.0, 0.0


def test_step_settles_without_offset():
    # A 1 mm step is not an admissible target (infinite speed); it shows the loop is stable
    # and the integrator leaves no offset: within 1 um after 60 ms, within 1 nm at 200 ms.
    err, u, _ = simulate(FinePidConfig(), lambda t: (1e-3, 0.0, 0.0), 200)
    assert np.abs(err[60:]).max() <= 1e-6
    assert abs(err[-1]) <= 1e-9
    assert np.abs(u).max() <= admissible_command_bound_m(AXIS)


def test_ramp_tracked_after_the_hold_transient():
    # Start on a 0.5 m/s ramp: the zero-order hold's inter-sample ripple does not start in
    # its periodic state, which costs at most 15 um; 20 ms later the error is below 0.5 um.
    v = 0.5
    err, _, _ = simulate(FinePidConfig(), lambda t: (-0.008 + v * t, v, 0.0), 30,
                         x0=(-0.008, v))
    assert np.abs(err).max() <= 15e-6
    assert np.abs(err[20:]).max() <= 0.5e-6


def test_feedforward_tracks_admissible_profile():
    # 80 m/s^2 bang-bang moves: the error comes from the hold at each acceleration jump
    # (< 15 um) and vanishes at rest (< 0.1 um 20 ms after the stop). Without the
    # feedforward the PID alone lags by more than 1 mm.
    err, _, _ = simulate(FinePidConfig(), bang_bang, 60)
    assert np.abs(err).max() <= 15e-6
    assert np.abs(err[60 - 1]) <= 0.1e-6
    err_fb, _, _ = simulate(FinePidConfig(feedforward=False), bang_bang, 60)
    assert np.abs(err_fb).max() > 1e-3


def test_integral_removes_ramp_error_of_a_mismatched_plant():
    # Plant 20 % slower and better damped than the model: the feedforward's velocity lag
    # is wrong by a constant; the integrator removes it (< 10 nm after 40 ms). Without it
    # the lag stays above 100 um.
    plant = dataclasses.replace(AXIS, omega_radps=AXIS.omega_radps * 0.8, zeta=0.9)
    v = 0.2
    ramp = (lambda t: (-0.008 + v * t, v, 0.0))
    err, _, _ = simulate(FinePidConfig(), ramp, 80, plant_axis=plant, x0=(-0.008, v))
    assert np.abs(err[40:]).max() <= 10e-9
    err_p, _, _ = simulate(FinePidConfig(ki_per_s=0.0), ramp, 80, plant_axis=plant,
                           x0=(-0.008, v))
    assert np.abs(err_p[40:]).max() > 100e-6


def test_saturation_is_clean_and_antiwindup_limits_overshoot():
    # The stage is blocked for 60 ms under a 5 mm target: the command rails at the clamp and
    # the integrator stays bounded; released, the loop recovers with less overshoot than
    # the same PID without back-calculation, and within 1 um after 100 ms.
    cfg = FinePidConfig()
    target = (lambda t: (5e-3, 0.0, 0.0))
    err, u, ctrl = simulate(cfg, target, 60, blocked_ticks=60)
    limit = admissible_command_bound_m(AXIS) * cfg.command_limit_scale
    assert ctrl.command_limit_m == pytest.approx(limit)
    assert np.abs(u).max() <= limit
    assert u[-1] == pytest.approx(limit)
    assert ctrl.saturated
    assert abs(ctrl.integral_m) <= limit
    err, u, _ = simulate(cfg, target, 260, blocked_ticks=60)
    err_nw, _, _ = simulate(dataclasses.replace(cfg, antiwindup_per_s=0.0), target, 260,
                            blocked_ticks=60)
    overshoot, overshoot_nw = -err[60:].min(), -err_nw[60:].min()
    assert overshoot < overshoot_nw
    assert np.abs(err[160:]).max() <= 1e-6
    assert np.abs(u).max() <= limit


@settings(derandomize=True, max_examples=examples(60, 12), deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-50.0, 50.0),
                          st.floats(-1e4, 1e4), st.floats(-1.0, 1.0)),
                min_size=1, max_size=30))
def test_command_never_exceeds_the_clamp(samples):
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    for pos, vel, acc, meas in samples:
        u = ctrl.step(pos, vel, acc, meas)
        assert np.isfinite(u)
        assert abs(u) <= ctrl.command_limit_m
        assert abs(ctrl.integral_m) <= ctrl.command_limit_m


def test_reset_reproduces_the_same_commands():
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    seq = [(1e-3 * i, 0.1, 5.0, 0.5e-3 * i) for i in range(20)]
    first = [ctrl.step(*s) for s in seq]
    ctrl.reset()
    assert [ctrl.step(*s) for s in seq] == first


def test_dual_controller_axes_are_independent():
    fine_y = FineAxisConfig(omega_radps=900.0, zeta=0.8)
    plant = PlantConfig(TimingConfig(), AxisPair(CoarseAxisConfig(), CoarseAxisConfig()),
                        AxisPair(AXIS, fine_y))
    dual = DualFineController(plant, FinePidConfig())
    sx = FineController(AXIS, plant.timing.tf_s, FinePidConfig())
    sy = FineController(fine_y, plant.timing.tf_s, FinePidConfig())
    for i in range(10):
        out = dual.step((1e-3, -2e-3), (0.1, 0.0), (0.0, 3.0), (1e-4 * i, 0.0))
        assert out[0] == sx.step(1e-3, 0.1, 0.0, 1e-4 * i)
        assert out[1] == sy.step(-2e-3, 0.0, 3.0, 0.0)


def test_rejects_bad_period_and_bad_gains():
    with pytest.raises(ValueError):
        FineController(AXIS, 0.0, FinePidConfig())
    with pytest.raises(ValueError):
        FinePidConfig(kp=-1.0)
    with pytest.raises(ValueError):
        FinePidConfig(feedforward=1)


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_a_target_beyond_the_stroke_leaves_the_plant_inside_it(sign):
    # a safe stop: the coarse stage brakes away from a held reference and the fine target
    # runs slowly past d_max,f (the stage can stop within a tick: v / Tf < a_max,f); the
    # exact inverse drives the plant onto the clamped target, which must leave it inside its
    # stroke at every tick, rounding included. (A target that runs into the stroke faster:
    # tests/test_stroke_brake.py.) The braking envelope holds the plant a_max,f Tf^2 / 8
    # inside the stroke (the room its position may take between ticks).
    cfg = FinePidConfig()
    ctrl = FineController(AXIS, TF_S, cfg)
    plant = FinePlant(AXIS, TF_S, substeps=4)
    plant.reset(0.0, 0.0)
    d = AXIS.stroke_m
    v = 0.2 * AXIS.a_max_mps2 * TF_S        # a slow run past the stroke, well inside the limits
    peak = 0.0
    for i in range(int(1.5 * d / v / TF_S)):
        target = sign * min(v * (i + 1) * TF_S, 1.5 * d)
        plant.advance(ctrl.step_exact(target, plant.pos_m, plant.vel_mps))
        peak = max(peak, abs(plant.pos_m))
    assert peak <= d
    assert peak >= ctrl.brake.bound_m * (1.0 - 1e-9)     # it did reach the stroke
    assert ctrl.brake.bound_m == pytest.approx(d - AXIS.a_max_mps2 * TF_S ** 2 / 8.0)
