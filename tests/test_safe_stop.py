"""The safety layer's inputs (dualstage_sim.safe_stop) and the fine node's reference hold."""

import math

from hypothesis import given, settings, strategies as st

import numpy as np
import pytest

from budget import examples
from dualstage_common.plant_config import CoarseAxisConfig, FineAxisConfig
from dualstage_fine.reference_hold import ReferenceHold
from dualstage_sim.plants import CoarsePlant, FinePlant
from dualstage_sim.safe_stop import CoarseBrake, Fault, fine_action_for, FineAction
from dualstage_sim.safe_stop import NeutralRamp

TF_S = 1e-3

coarse_axes = st.builds(
    CoarseAxisConfig, inertia_kg=st.floats(1.0, 200.0), damping_nspm=st.floats(0.0, 1000.0),
    gain_n_per_nm=st.floats(50.0, 2000.0), u_max_nm=st.floats(0.05, 5.0),
    stroke_m=st.just(0.5), v_max_mps=st.floats(0.1, 2.0))
fine_axes = st.builds(
    # (bandwidths and limits of beam steerers; the ramp takes stroke / v_c, which for slow,
    # weak stages is seconds of 10-substep plant steps, hence the lower bounds)
    FineAxisConfig, omega_radps=st.floats(2 * math.pi * 20, 2 * math.pi * 150),
    zeta=st.floats(0.4, 1.5), stroke_m=st.floats(0.001, 0.02), v_max_mps=st.floats(0.1, 5.0),
    a_max_mps2=st.floats(50.0, 500.0))


@settings(derandomize=True, max_examples=examples(150, 20), deadline=None)
@given(coarse_axes, st.floats(-1.0, 1.0))
def test_coarse_brake_stops_within_torque_limit_and_time_bound(axis, speed_share):
    v0 = speed_share * axis.v_max_mps
    brake = CoarseBrake(axis, TF_S)
    plant = CoarsePlant(axis, TF_S, 4)
    plant.reset(0.0, v0)
    bound_s = brake.stop_time_bound_s(v0, TF_S)
    ticks = 0
    while abs(plant.vel_mps) > 1e-9:
        u = brake.torque_nm(plant.pos_m, plant.vel_mps)
        assert abs(u) <= axis.u_max_nm
        plant.advance(u)
        ticks += 1
        assert ticks * TF_S <= bound_s, 'braking took longer than its bound'
    # it never reverses: the position moves monotonically toward the stop
    assert plant.pos_m * v0 >= 0.0


@settings(derandomize=True, max_examples=examples(60, 10), deadline=None)
@given(fine_axes, st.floats(-1.0, 1.0))
def test_neutral_ramp_keeps_the_fine_plant_within_its_limits(axis, stroke_share):
    # From rest at any command within the stroke, the ramp brings the fine stage to 0 with
    # the plant's own speed and acceleration (inside the tick too: 10 substeps) within limits.
    u0 = stroke_share * axis.stroke_m
    plant = FinePlant(axis, TF_S, 10)
    plant.reset(u0, 0.0)
    ramp = NeutralRamp(axis, TF_S, u0)
    bound_s = ramp.duration_bound_s()
    ticks = 0
    while not ramp.done:
        plant.advance(ramp.next_m())
        ticks += 1
        assert plant.peak_abs_acc_mps2 <= axis.a_max_mps2
        assert plant.peak_speed_mps <= axis.v_max_mps
        assert abs(plant.pos_m) <= axis.stroke_m
    assert ticks * TF_S <= bound_s
    assert ramp.command_m == 0.0


def test_fine_action_per_fault():
    assert fine_action_for(Fault.COARSE_CMD) == FineAction.HOLD
    assert fine_action_for(Fault.FINE_CMD) == FineAction.NEUTRAL
    assert fine_action_for(Fault.GOVERNOR) == FineAction.TRACK


def test_fault_values_match_the_message():
    msgs = pytest.importorskip('dualstage_msgs.msg')
    s = msgs.StageState
    assert (s.FAULT_NONE, s.FAULT_COARSE_CMD, s.FAULT_FINE_CMD, s.FAULT_GOVERNOR) == tuple(
        int(f) for f in Fault)


@settings(derandomize=True, max_examples=examples(200, 25), deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(1.0, 200.0))
def test_reference_hold_stops_within_the_reference_limits(vx, vy, a_max):
    start = (0.1, -0.2)
    hold = ReferenceHold(start, (vx, vy), (a_max, a_max), TF_S)
    pos, vel, acc = hold.samples(int(2.0 / a_max / TF_S) + 5)
    assert np.all(np.abs(acc) <= a_max * (1 + 1e-12))
    assert np.all(np.abs(np.diff(vel, axis=0)) <= a_max * TF_S * (1 + 1e-12))
    assert hold.at_rest and np.all(vel[-1] == 0.0)
    # it stops within the braking distance v^2 / (2 a) plus one tick of travel
    for axis, v in enumerate((vx, vy)):
        assert abs(pos[-1, axis] - start[axis]) <= v * v / (2 * a_max) + abs(v) * TF_S + 1e-12


def test_reference_hold_refuses_a_non_positive_limit():
    with pytest.raises(ValueError, match='a_max_mps2'):
        ReferenceHold((0, 0), (0, 0), (1.0, 0.0), TF_S)
