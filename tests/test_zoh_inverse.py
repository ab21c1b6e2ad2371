"""Tests for dualstage_fine.zoh_inverse and the exact mode of the fine loop (issue 16.2)."""

from budget import examples
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common import fine_model
from dualstage_common.plant_config import AxisPair, CoarseAxisConfig, FineAxisConfig
from dualstage_common.plant_config import PlantConfig, TimingConfig
from dualstage_fine.config import FinePidConfig
from dualstage_fine.pid import FineController
from dualstage_fine.tracker import FineTracker
from dualstage_fine.zoh_inverse import ZohInverse
from dualstage_sim.plants import DualStagePlant, FinePlant

TF_S = 1e-3
AXIS = FineAxisConfig()
FINE_SUBSTEPS = 2000        # a dense look inside the tick, far denser than the interval's


def tick_peak_acceleration(axis, pos, vel, u, tf_s=TF_S, n=FINE_SUBSTEPS):
    """Return max |y''| over one tick under u held, sampled densely (an outside check)."""
    plant = FinePlant(axis, tf_s, substeps=n)
    plant.reset(pos, vel)
    plant.advance(u)
    return plant.peak_abs_acc_mps2


@settings(derandomize=True, max_examples=examples(60, 12), deadline=None)
@given(pos=st.floats(-0.01, 0.01), vel=st.floats(-0.5, 0.5), nxt=st.floats(-0.01, 0.01))
def test_one_step_inverse_lands_exactly_on_the_next_position(pos, vel, nxt):
    inv = ZohInverse(AXIS, TF_S)
    u = inv.command_to(nxt, pos, vel)
    plant = FinePlant(AXIS, TF_S, substeps=4)
    plant.reset(pos, vel)
    plant.advance(u)
    assert plant.pos_m == pytest.approx(nxt, abs=1e-15)


@settings(derandomize=True, max_examples=examples(80, 12), deadline=None)
@given(pos=st.floats(-0.01, 0.01), vel=st.floats(-0.4, 0.4), wanted=st.floats(-0.02, 0.02))
def test_a_feasible_safe_command_holds_the_acceleration_limit_inside_the_tick(pos, vel,
                                                                              wanted):
    inv = ZohInverse(AXIS, TF_S)
    safe = inv.safe_command(wanted, pos, vel, AXIS.a_max_mps2)
    if safe.feasible:
        peak = tick_peak_acceleration(AXIS, pos, vel, safe.command_m)
        assert peak <= AXIS.a_max_mps2 * (1 + 1e-12)
        if not safe.limited:
            assert safe.command_m == wanted


def test_a_safe_wanted_command_is_kept_and_an_unsafe_one_is_moved():
    inv = ZohInverse(AXIS, TF_S)
    small = inv.safe_command(1e-6, 0.0, 0.0, AXIS.a_max_mps2)
    assert small.command_m == 1e-6 and not small.limited and small.feasible
    big = inv.safe_command(1e-3, 0.0, 0.0, AXIS.a_max_mps2)     # w^2 1 mm = 395 m/s^2
    assert big.limited and big.feasible and big.command_m < 1e-3
    assert tick_peak_acceleration(AXIS, 0.0, 0.0, 1e-3) > AXIS.a_max_mps2
    assert tick_peak_acceleration(AXIS, 0.0, 0.0, big.command_m) <= AXIS.a_max_mps2


def test_a_stage_too_fast_for_its_limit_under_the_hold_is_reported_infeasible():
    # the hold alone sweeps y'' by about w^2 |v| Tf: 395 m/s^2 at 1 m/s, far beyond 100
    inv = ZohInverse(AXIS, TF_S)
    assert not inv.safe_command(0.0, 0.0, 1.0, AXIS.a_max_mps2).feasible


def test_step_exact_tracks_a_smooth_target_exactly_at_the_ticks():
    # a target the fine stage can follow from rest: 1 mm (1 - cos) at 20 Hz (16 m/s^2, 0.13 m/s)
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    plant = FinePlant(AXIS, TF_S, substeps=4)

    def target(i):
        return 1e-3 * (1.0 - np.cos(2 * np.pi * 20.0 * i * TF_S))

    errors, peaks = [], []
    for i in range(200):
        u = ctrl.step_exact(target(i + 1), plant.pos_m, plant.vel_mps)
        plant.advance(u)
        errors.append(plant.pos_m - target(i + 1))
        peaks.append(plant.peak_abs_acc_mps2)
    assert np.max(np.abs(errors)) < 1e-12
    assert max(peaks) <= AXIS.a_max_mps2
    assert ctrl.acc_limited == 0


def test_step_exact_gives_up_exactness_before_the_acceleration_limit():
    # a 1 mm step of the target: following it in one tick needs far more than a_max,f
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    plant = FinePlant(AXIS, TF_S, substeps=50)
    peaks = []
    for _ in range(60):
        u = ctrl.step_exact(1e-3, plant.pos_m, plant.vel_mps)
        plant.advance(u)
        peaks.append(plant.peak_abs_acc_mps2)
    assert max(peaks) <= AXIS.a_max_mps2 * (1 + 1e-12)
    assert ctrl.acc_limited > 0
    assert plant.pos_m == pytest.approx(1e-3, abs=1e-9)      # and still gets there


def test_tracker_uses_the_next_periods_first_sample_at_the_last_tick():
    # coarse at rest, ref a smooth ramp-up over two periods: the beam is on ref at every tick
    # only if the last tick of the first period aims at the next period's first sample
    plant_cfg = PlantConfig(TimingConfig(), AxisPair(CoarseAxisConfig(), CoarseAxisConfig()),
                            AxisPair(AXIS, AXIS))
    nf = plant_cfg.timing.nf
    tracker = FineTracker(plant_cfg, FinePidConfig())
    plants = DualStagePlant(plant_cfg, substeps=4)
    plants.reset((0.0, 0.0))
    i_all = np.arange(2 * nf + 1)
    ref_x = 2e-3 * (1 - np.cos(np.pi * i_all / (2 * nf))) / 2
    ref = np.stack([ref_x, np.zeros_like(ref_x)], axis=1)
    vel = np.gradient(ref, TF_S, axis=0)
    acc = np.gradient(vel, TF_S, axis=0)
    errors = []
    for k in range(2):
        sl = slice(k * nf, (k + 1) * nf)
        tracker.begin_period(vel[sl], acc[sl], (0.0, 0.0), ref[sl], ref[(k + 1) * nf])
        for j in range(nf):
            i = k * nf + j
            cmd, _ = tracker.tick(j, ref[i], vel[i], plants.coarse_pos_m, plants.coarse_vel_mps,
                                  plants.fine_pos_m, plants.fine_vel_mps)
            plants.advance((0.0, 0.0), cmd)
            errors.append(np.max(np.abs(plants.beam_pos_m - ref[i + 1])))
    assert max(errors) < 1e-12


def test_inverse_rejects_a_bad_period():
    with pytest.raises(ValueError):
        ZohInverse(AXIS, 0.0)
    with pytest.raises(ValueError):
        ZohInverse(AXIS, TF_S, samples=0)


def test_fine_model_step_and_inverse_agree():
    a, b = fine_model.discretize(AXIS, TF_S)
    inv = ZohInverse(AXIS, TF_S)
    assert inv.next_state(1e-3, 0.1, 2e-3) == pytest.approx(
        tuple(a @ np.array([1e-3, 0.1]) + b * 2e-3), rel=1e-12)


def test_step_exact_pid_corrects_a_model_error_without_offset():
    # the plant 20 % slower than the model: the PID on the model's miss brings it to rest on
    # a held target (eq. 6 has unit DC gain), and the acceleration limit still holds
    slow = FineAxisConfig(omega_radps=0.8 * AXIS.omega_radps)
    ctrl = FineController(AXIS, TF_S, FinePidConfig())
    plant = FinePlant(slow, TF_S, substeps=8)
    for _ in range(300):
        plant.advance(ctrl.step_exact(2e-4, plant.pos_m, plant.vel_mps))
    assert plant.pos_m == pytest.approx(2e-4, abs=1e-9)


@settings(derandomize=True, max_examples=examples(40, 8), deadline=None)
@given(pos=st.floats(-0.005, 0.005), vel=st.floats(-0.2, 0.2), wanted=st.floats(-0.01, 0.01))
def test_a_fast_light_stage_whose_acceleration_gain_changes_sign_in_a_tick(pos, vel, wanted):
    # w_f Tf = 2.5 rad at zeta 0.3: d(t) = dy''/du turns negative inside the tick
    axis = FineAxisConfig(omega_radps=2500.0, zeta=0.3)
    inv = ZohInverse(axis, TF_S)
    assert np.min(inv._d) < 0.0 < np.max(inv._d)
    safe = inv.safe_command(wanted, pos, vel, axis.a_max_mps2)
    if safe.feasible:
        assert tick_peak_acceleration(axis, pos, vel, safe.command_m) <= \
            axis.a_max_mps2 * (1 + 1e-12)


def test_the_fast_light_stage_at_rest_gets_a_moved_but_safe_command():
    axis = FineAxisConfig(omega_radps=2500.0, zeta=0.3)
    inv = ZohInverse(axis, TF_S)
    safe = inv.safe_command(1e-4, 0.0, 0.0, axis.a_max_mps2)   # w^2 0.1 mm = 625 m/s^2
    assert safe.feasible and safe.limited and 0.0 < safe.command_m < 1e-4
    assert tick_peak_acceleration(axis, 0.0, 0.0, safe.command_m) <= axis.a_max_mps2
    assert tick_peak_acceleration(axis, 0.0, 0.0, 1e-4) > axis.a_max_mps2


@settings(derandomize=True, max_examples=examples(60, 12), deadline=None)
@given(st.lists(st.tuples(st.floats(-3.0, 3.0), st.sampled_from([-2.0, -0.5, 0.0, 0.7, 1.5])),
                min_size=1, max_size=6), st.floats(0.1, 5.0))
def test_row_gains_give_exactly_the_commands_that_hold_every_row(rows, a_lim):
    from dualstage_fine.zoh_inverse import RowGains
    offset = np.array([r[0] for r in rows])
    gain = np.array([r[1] for r in rows])
    lo, hi = RowGains(gain).interval(offset, a_lim)
    for u in np.linspace(-20.0, 20.0, 801):
        holds = bool(np.all(np.abs(offset + gain * u) <= a_lim + 1e-12))
        inside = lo - 1e-9 <= u <= hi + 1e-9
        assert holds == inside or min(abs(u - lo), abs(u - hi)) < 1e-6, (u, lo, hi)
