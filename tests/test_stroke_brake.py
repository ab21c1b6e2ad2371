"""Tests for dualstage_fine.stroke_brake: a safe stop that runs into the stroke stays inside it."""

import dataclasses

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common import fine_model
from dualstage_common.plant_config import FineAxisConfig
from dualstage_fine.config import FinePidConfig
from dualstage_fine.pid import STROKE_ROUNDING_MARGIN, FineController
from dualstage_fine.stroke_brake import StrokeBrake
from dualstage_fine.zoh_inverse import ZohInverse
from dualstage_sim.plants import FinePlant

from budget import examples

TF_S = 1e-3
AXIS = FineAxisConfig()
SUBSTEPS = 16


def run_into_stroke(axis, speed_mps, sign, ctrl=None, ticks=None):
    """
    Drive the fine stage after a target that runs at speed_mps past the stroke (a safe stop).

    The target starts at rest at 0.5 d_max,f and accelerates at a_max,f / 2 up to speed_mps
    (a target the stage can follow exactly), then runs on past the stroke, clamped by the
    controller. Return (controller, peak |y| between ticks [m], peak |y''| [m/s^2]), the peaks
    on the plant's own trajectory (substeps; the position between substeps by its chord bound).
    """
    ctrl = ctrl or FineController(axis, TF_S, FinePidConfig())
    plant = FinePlant(axis, TF_S, substeps=SUBSTEPS)
    d = axis.stroke_m
    plant.reset(sign * 0.5 * d, 0.0)
    acc = 0.5 * axis.a_max_mps2
    t_acc = speed_mps / acc
    n = ticks or int((t_acc + 2.0 * d / speed_mps) / TF_S) + 200
    h = TF_S / SUBSTEPS
    peak_pos, peak_acc = 0.5 * d, 0.0
    for i in range(n):
        t = (i + 1) * TF_S
        s = 0.5 * acc * t * t if t < t_acc else 0.5 * acc * t_acc ** 2 + speed_mps * (t - t_acc)
        target = sign * (0.5 * d + s)
        before = plant.pos_m
        plant.advance(ctrl.step_exact(target, plant.pos_m, plant.vel_mps))
        peak_acc = max(peak_acc, plant.peak_abs_acc_mps2)
        # between substeps |y| leaves the larger end value by at most peak |y''| h^2 / 8
        peak_pos = max(peak_pos, abs(before), abs(plant.pos_m)
                       + plant.peak_abs_acc_mps2 * h * h / 8.0)
    return ctrl, peak_pos, peak_acc, plant


@pytest.mark.parametrize('sign', [1.0, -1.0])
@pytest.mark.parametrize('speed_mps', [0.05, 0.15, 0.3])
def test_a_target_running_fast_into_the_stroke_stops_the_plant_inside_it(speed_mps, sign):
    ctrl, peak_pos, peak_acc, plant = run_into_stroke(AXIS, speed_mps, sign)
    assert peak_pos <= AXIS.stroke_m
    assert peak_acc <= AXIS.a_max_mps2 * (1.0 + 1e-9)
    assert ctrl.brake_limited > 0 and ctrl.brake_outside == 0
    # it ends at rest next to the stroke (within the envelope's margin a_max,f Tf^2 / 8)
    assert abs(plant.vel_mps) < 1e-9
    assert abs(plant.pos_m) >= ctrl.brake.bound_m * (1.0 - 1e-9)


@pytest.mark.parametrize('speed_mps', [0.15, 0.3])
def test_without_the_envelope_the_same_run_overshoots(speed_mps, monkeypatch):
    # the scenario above can fail: with an envelope that admits every state the stage
    # overshoots by about v^2 / (2 a_max,f) (README's former known limitation)
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    monkeypatch.setattr(ctrl.brake, 'admits', lambda pos, vel: True)
    _, peak_pos, _, _ = run_into_stroke(AXIS, speed_mps, 1.0, ctrl=ctrl)
    assert peak_pos > AXIS.stroke_m + 0.2 * speed_mps ** 2 / (2.0 * AXIS.a_max_mps2)


@settings(max_examples=examples(15, 5), deadline=None, derandomize=True)
@given(omega_scale=st.floats(0.3, 3.0), zeta=st.floats(0.3, 1.2),
       a_scale=st.floats(0.3, 3.0), stroke_scale=st.floats(0.3, 3.0),
       speed_share=st.floats(0.05, 0.9), sign=st.sampled_from([1.0, -1.0]))
def test_drawn_machines_brake_inside_the_stroke_within_a_max(omega_scale, zeta, a_scale,
                                                              stroke_scale, speed_share, sign):
    axis = dataclasses.replace(AXIS, omega_radps=AXIS.omega_radps * omega_scale, zeta=zeta,
                               a_max_mps2=AXIS.a_max_mps2 * a_scale,
                               stroke_m=AXIS.stroke_m * stroke_scale)
    ctrl = FineController(axis, TF_S, FinePidConfig())
    # the target's speed: a share of the fastest speed the envelope can brake from
    v_top = max(law.speed_bound_mps for law in ctrl.brake.laws)
    speed = speed_share * min(v_top, axis.v_max_mps)
    ctrl, peak_pos, peak_acc, _ = run_into_stroke(axis, speed, sign, ctrl=ctrl)
    # started inside the envelope (at rest), the state never leaves it (recursion)
    assert ctrl.brake_outside == 0
    assert peak_pos <= axis.stroke_m
    # the stage's own acceleration: within a_max,f wherever the tick allows any command (a
    # fast ramp-up on a drawn machine may pass the hold's ripple limit, counted)
    if ctrl.acc_infeasible == 0:
        assert peak_acc <= axis.a_max_mps2 * (1.0 + 1e-9)


@settings(max_examples=examples(20, 6), deadline=None, derandomize=True)
@given(law_index=st.integers(0, 23), pos_share=st.floats(-1.0, 1.0),
       vel_share=st.floats(-1.0, 1.0), omega_scale=st.floats(0.3, 3.0),
       zeta=st.floats(0.3, 1.2))
def test_a_state_in_a_law_set_stays_in_the_stroke_and_a_max_under_that_law(
        law_index, pos_share, vel_share, omega_scale, zeta):
    axis = dataclasses.replace(AXIS, omega_radps=AXIS.omega_radps * omega_scale, zeta=zeta)
    inv = ZohInverse(axis, TF_S)
    brake = StrokeBrake(inv, axis.stroke_m * (1.0 - STROKE_ROUNDING_MARGIN))
    law = brake.laws[law_index]
    vel = vel_share * law.speed_bound_mps
    # a position of the law's set S_j: |y| <= d' and |y + gamma v| <= d'
    d = brake.bound_m
    lo, hi = max(-d, -d - law.stop_gain_s * vel), min(d, d - law.stop_gain_s * vel)
    if lo > hi:
        return
    pos = lo + 0.5 * (pos_share + 1.0) * (hi - lo)
    plant = FinePlant(axis, TF_S, substeps=SUBSTEPS)
    plant.reset(pos, vel)
    h = TF_S / SUBSTEPS
    n = 0
    for n in range(1, 3001):
        assert brake.law_of(plant.pos_m, plant.vel_mps) is not None     # invariant
        plant.advance(brake.law_command(law, plant.pos_m, plant.vel_mps))
        assert plant.peak_abs_acc_mps2 <= axis.a_max_mps2 * (1.0 + 1e-9)
        assert abs(plant.pos_m) + plant.peak_abs_acc_mps2 * h * h / 8.0 <= axis.stroke_m
        if abs(plant.vel_mps) < 1e-12:
            break
    # it runs to the rest point y + gamma v as the law says: y(n) = y + gamma v (1 - mu^n)
    expected = pos + law.stop_gain_s * vel * (1.0 - law.rate ** n)
    assert abs(plant.pos_m - expected) <= 1e-9 * axis.stroke_m


def test_the_law_is_exact_on_the_zoh_model():
    # v(n+1) = mu v(n), y(n+1) = y(n) + delta v(n), independent of y
    inv = ZohInverse(AXIS, TF_S)
    brake = StrokeBrake(inv, AXIS.stroke_m)
    a, b = fine_model.discretize(AXIS, TF_S)
    for law in brake.laws:
        for pos, vel in ((0.0, 0.1), (3e-3, -0.2), (-7e-3, 0.05)):
            u = brake.law_command(law, pos, vel)
            nxt = a @ np.array([pos, vel]) + b * u
            assert nxt[1] == pytest.approx(law.rate * vel, rel=1e-9, abs=1e-15)
            assert nxt[0] + law.stop_gain_s * nxt[1] == pytest.approx(
                pos + law.stop_gain_s * vel, rel=1e-9, abs=1e-15)


def test_tracking_inside_the_envelope_is_untouched():
    # a target moving well inside the stroke: the envelope never moves a command
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    plant = FinePlant(AXIS, TF_S)
    amp = 0.5 * AXIS.stroke_m
    w = 20.0                                   # [rad/s]: 0.1 m/s, 2 m/s^2
    for i in range(2000):
        target = amp * np.sin(w * (i + 1) * TF_S)
        plant.advance(ctrl.step_exact(target, plant.pos_m, plant.vel_mps))
        if i > 5:
            assert abs(plant.pos_m - target) < 1e-12
    assert ctrl.brake_limited == 0 and ctrl.brake_outside == 0


def test_rejects_a_bad_stroke_bound():
    inv = ZohInverse(AXIS, TF_S)
    with pytest.raises(ValueError):
        StrokeBrake(inv, 0.0)
    with pytest.raises(ValueError):
        StrokeBrake(inv, 2.0 * AXIS.stroke_m)
