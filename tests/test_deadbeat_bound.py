"""Tests for dualstage_fine.deadbeat_bound: the exact clip-free condition of the fine loop."""

import dataclasses

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import FineAxisConfig
from dualstage_fine.config import FinePidConfig
from dualstage_fine.deadbeat_bound import DeadbeatBound
from dualstage_fine.pid import FineController
from dualstage_fine.zoh_inverse import ZohInverse
from dualstage_sim.plants import FinePlant

from budget import examples

TF_S = 1e-3
AXIS = FineAxisConfig()
SUBSTEPS = 16
TICKS = 120


def bang_bang_move(axis, acc_share, top_speed_mps, n):
    """A rest-to-rest move of ref's shape (eq. 8): +A up to the top speed, -A, then rest."""
    acc = acc_share * axis.a_max_mps2
    t = np.arange(n + 1) * TF_S
    th = top_speed_mps / acc
    t1, t2 = np.minimum(t, th), np.clip(t - th, 0.0, th)
    return -0.3 * axis.stroke_m + 0.5 * acc * t1 ** 2 + acc * th * t2 - 0.5 * acc * t2 ** 2


def sines(axis, amps, omegas, phases, n):
    t = np.arange(n + 1) * TF_S
    r = np.zeros(n + 1)
    for a, w, ph in zip(amps, omegas, phases):
        r += a * axis.stroke_m * (np.sin(w * t + ph) - np.sin(ph))
    return r


def run_loop(axis, targets):
    """Run the fine loop on the plant from rest on r(0); return per-tick plant records."""
    ctrl = FineController(axis, TF_S, FinePidConfig())
    plant = FinePlant(axis, TF_S, substeps=SUBSTEPS)
    plant.reset(targets[0], 0.0)
    rows = []
    for i in range(len(targets) - 1):
        limited = ctrl.acc_limited
        v_before = plant.vel_mps
        plant.advance(ctrl.step_exact(targets[i + 1], plant.pos_m, plant.vel_mps))
        rows.append((ctrl.acc_limited > limited, plant.pos_m, v_before,
                     plant.peak_abs_acc_mps2))
    return ctrl, rows


@settings(max_examples=examples(25, 8), deadline=None, derandomize=True)
@given(omega_scale=st.floats(0.5, 2.0), zeta=st.floats(0.4, 1.0),
       a_scale=st.floats(0.3, 3.0),
       shape=st.one_of(
           st.tuples(st.just('move'), st.floats(0.05, 1.5), st.floats(0.005, 0.4)),
           st.tuples(st.just('sines'),
                     st.lists(st.floats(0.0, 0.1), min_size=1, max_size=3),
                     st.lists(st.floats(5.0, 400.0), min_size=3, max_size=3),
                     st.lists(st.floats(0.0, 6.28), min_size=3, max_size=3))))
def test_the_condition_predicts_the_clip_and_clip_free_ticks_are_exact(omega_scale, zeta,
                                                                       a_scale, shape):
    axis = dataclasses.replace(AXIS, omega_radps=AXIS.omega_radps * omega_scale, zeta=zeta,
                               a_max_mps2=AXIS.a_max_mps2 * a_scale)
    if shape[0] == 'move':
        targets = bang_bang_move(axis, shape[1], shape[2], TICKS)
    else:
        targets = sines(axis, shape[1], shape[2], shape[3], TICKS)
    bound = DeadbeatBound(ZohInverse(axis, TF_S))
    ticks = bound.along(targets)
    ctrl, rows = run_loop(axis, targets)
    assert ctrl.brake_limited == 0
    a_max = axis.a_max_mps2
    for i, (tick, (limited, pos, vel, peak_acc)) in enumerate(zip(ticks, rows)):
        # the predicted velocity is the plant's while no tick has clipped
        assert vel == pytest.approx(tick.vel_mps, rel=1e-6, abs=1e-12)
        if abs(tick.peak_bound_mps2 - a_max) < 1e-6 * a_max:
            break                      # on the edge: rounding decides, nothing to compare
        # the condition is exactly the clip of safe_command
        assert limited == (not tick.clip_free)
        if limited:
            break
        # clip-free: the plant lands on the target, within a_max,f, under the linear bound
        assert abs(pos - targets[i + 1]) <= 1e-12 * axis.stroke_m
        assert peak_acc <= a_max * (1.0 + 1e-9)
        # (rounding of a position of mm at w_f^2: 1e-9 a_max,f absolute)
        assert peak_acc <= (bound.linear_bound_mps2(tick.speed_mps, tick.vel_mps) * (1 + 1e-9)
                            + 1e-9 * a_max)


def test_a_ramp_is_clip_free_below_a_max_over_the_speed_gain():
    bound = DeadbeatBound(ZohInverse(AXIS, TF_S))
    s_ok = 0.99 * AXIS.a_max_mps2 / bound.speed_gain_ps
    v_ok = bound.ramp_ratio * s_ok                         # q = 0: settled on the ramp
    assert bound.tick(s_ok, v_ok).clip_free
    # and a ramp well beyond it clips (the hold's ripple, w_f^2 |s| Tf / 2, exceeds a_max,f)
    s_bad = 1.5 * AXIS.a_max_mps2 / (AXIS.omega_radps ** 2 * TF_S / 2.0)
    assert not bound.tick(s_bad, bound.ramp_ratio * s_bad).clip_free


def test_a_constant_target_acceleration_settles_to_the_stated_lead():
    # q -> -kappa A Tf / (1 - p): the plant's velocity lead over the coming tick's speed
    bound = DeadbeatBound(ZohInverse(AXIS, TF_S))
    acc = 30.0
    t = np.arange(200) * TF_S
    ticks = bound.along(0.5 * acc * t * t)
    q = ticks[-1].vel_mps - bound.ramp_ratio * ticks[-1].speed_mps
    assert q == pytest.approx(-bound.ramp_ratio * acc * TF_S / (1.0 - bound.pole), rel=1e-6)
    assert -1.0 < bound.pole < 0.0           # the alternating sampling zero of eq. 6's ZOH


def test_the_linear_bound_holds_on_drawn_states():
    bound = DeadbeatBound(ZohInverse(AXIS, TF_S))
    rng = np.random.default_rng(3)
    for s, v in rng.uniform(-0.5, 0.5, size=(500, 2)):
        assert bound.tick(s, v).peak_bound_mps2 <= bound.linear_bound_mps2(s, v) * (1 + 1e-12)
