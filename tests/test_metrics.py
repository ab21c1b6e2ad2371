"""Tests for dualstage_sim.metrics on hand-made trajectories with known answers."""

import numpy as np
import pytest

from dualstage_sim.metrics import beam_error_at_arrivals, compute_metrics, METRIC_KEYS
from dualstage_sim.metrics import position_peaks_m, RATIO_KEYS, target_arrivals
from dualstage_sim.metrics import TARGET_RATIO_KEYS
from dualstage_sim.trajectory import Trajectory

TF = 1e-3


def trajectory(ref, beam_offset=None):
    """Build a Trajectory of two steps: the coarse stage on ref, the fine stage offset."""
    ref = np.asarray(ref, dtype=float)
    n = len(ref)
    vel = np.diff(ref, axis=0, append=ref[-1:]) / TF     # forward difference: 0 on arrival
    fine = np.zeros((n, 2)) if beam_offset is None else np.asarray(beam_offset, dtype=float)
    zeros = np.zeros((n, 2))
    unused = {name: zeros for name in ('fine_vel_mps', 'fine_acc_mps2', 'fine_cmd_m')}
    unused.update({'step_t_s': np.array([0.0, 0.025]), 'step_k': np.array([0, 1]),
                   'speed_scale': np.ones(2), 'mpc_iterations': np.zeros((2, 2), dtype=int),
                   'stroke_bound_m': np.full((2, 2), 0.008),
                   'ys_bar_next_m': np.zeros((2, 2))})
    return Trajectory.from_arrays({
        **unused, 't_s': np.arange(n) * TF, 'ref_pos_m': ref, 'ref_vel_mps': vel,
        'ref_acc_mps2': np.zeros((n, 2)), 'coarse_vel_mps': vel - 1.5,
        'coarse_acc_mps2': np.full((n, 2), -50.0), 'tf_s': np.array(TF),
        'coarse_pos_m': ref - 0.004, 'fine_pos_m': 0.004 + fine,
        'torque_nm': np.full((n, 2), 0.25), 'coarse_peak_speed_mps': np.full((n, 2), 0.19),
        'fine_peak_speed_mps': np.full((n, 2), 2.4), 'fine_peak_acc_mps2': zeros + 70.0,
        'targets_m': np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01]]),
        'dwell_s': np.array([0.0, 0.0, 0.02]), 'target_tol_m': np.array(1e-5),
        'coarse_u_max_nm': np.array([0.5, 0.5]), 'coarse_v_max_mps': np.array([0.95, 0.95]),
        'coarse_stroke_m': np.array([0.25, 0.25]), 'fine_stroke_m': np.array([0.01, 0.008]),
        'fine_v_max_mps': np.array([3.0, 3.0]), 'fine_a_max_mps2': np.array([100.0, 100.0]),
        'mpc_solve_s': np.array([[1e-3, 2e-3], [3e-3, 1e-3]]),
        'mpc_ok': np.array([[True, True], [True, False]]),
        'governor_status': np.array([0, 1]), 'status_slowed': np.array(1),
        'status_fallback': np.array(2), 'step_compute_s': np.array([0.01, 0.03]),
        'ts_s': np.array(0.025)})


def path():
    """Rest on P0 for 5 ticks, move to P1 in 10, rest 5, move to P2 in 10, rest 40."""
    seg = [np.zeros((5, 2))]
    seg.append(np.stack([np.linspace(0, 0.01, 11)[1:], np.zeros(10)], axis=1))
    seg.append(np.tile([0.01, 0.0], (5, 1)))
    seg.append(np.stack([np.full(10, 0.01), np.linspace(0, 0.01, 11)[1:]], axis=1))
    seg.append(np.tile([0.01, 0.01], (40, 1)))
    return np.concatenate(seg)


def test_arrivals_are_the_first_ticks_at_rest_on_each_target():
    t = trajectory(path())
    np.testing.assert_array_equal(target_arrivals(t.ref_pos_m, t.ref_acc_mps2, t.targets_m, TF),
                                  [0, 14, 29])


def test_an_arrival_between_two_ticks_is_the_nearest_tick():
    # ref decelerates at 80 m/s^2 onto P1 = (0.01, 0) at t* = 10.3 ticks and leaves at once
    # along y, accelerating at 80 m/s^2: no tick lies exactly on P1.
    a, t_star = 80.0, 10.3 * TF
    t = np.arange(40) * TF
    before = t < t_star
    x = np.where(before, 0.01 - 0.5 * a * (t_star - t) ** 2, 0.01)
    y = np.where(before, 0.0, 0.5 * a * (t - t_star) ** 2)
    acc = np.stack([np.where(before, a, 0.0), np.where(before, 0.0, a)], axis=1)
    ref = np.stack([x, y], axis=1)
    ref[:3] = ref[3]                    # start at rest near P0 (far from P1)
    targets = np.array([ref[0], [0.01, 0.0], [0.01, y[-1]]])
    assert np.all(np.max(np.abs(ref - targets[1]), axis=1) > 0)
    np.testing.assert_array_equal(target_arrivals(ref, acc, targets, TF), [0, 10, 39])


def test_metrics_of_a_perfect_run():
    m = compute_metrics(trajectory(path()))
    assert tuple(m) == METRIC_KEYS
    assert m['points_total'] == 3 and m['points_reached'] == 3
    assert m['inspection_time_s'] == pytest.approx(29 * TF + 0.02)
    # the limits, on the plants: fine y_f = 0.004 m plus the inter-tick bound of 70 m/s^2
    assert m['max_fine_stroke_ratio'] == pytest.approx((0.004 + 70.0 * TF ** 2 / 8) / 0.008)
    assert m['max_coarse_torque_ratio'] == pytest.approx(0.5)
    assert m['max_coarse_speed_ratio'] == pytest.approx(0.2)
    assert m['max_coarse_stroke_ratio'] == pytest.approx((0.006 + 50.0 * TF ** 2 / 8) / 0.25)
    assert m['max_fine_speed_ratio'] == pytest.approx(2.4 / 3.0)
    assert m['max_fine_accel_ratio'] == pytest.approx(70.0 / 100.0)
    # the fine target ref - y_s under its own names
    assert m['target_fine_stroke_ratio'] == pytest.approx(0.004 / 0.008)
    assert m['target_fine_speed_ratio'] == pytest.approx(0.5)
    assert m['target_fine_accel_ratio'] == pytest.approx(0.5)
    assert m['max_beam_error_m'] == pytest.approx(0.0, abs=1e-15)
    assert m['mpc_infeasible_steps'] == 1 and m['slowdown_steps'] == 1
    assert m['fallback_steps'] == 0 and m['deadline_misses'] == 1
    assert m['mpc_solve_ms_mean'] == pytest.approx(3.5)
    assert m['coarse_peak_speed_mps'] == pytest.approx(0.19)


def test_a_beam_off_target_at_arrival_is_not_reached_and_delays_inspection():
    n = len(path())
    offset = np.zeros((n, 2))
    offset[29:35, 1] = 2e-5            # 20 um off for 6 ticks after the last arrival
    t = trajectory(path(), offset)
    m = compute_metrics(t)
    assert m['points_reached'] == 2
    assert m['inspection_time_s'] == pytest.approx(35 * TF + 0.02)
    assert m['max_beam_error_m'] == pytest.approx(2e-5)
    errors = beam_error_at_arrivals(t)
    assert errors[2] == pytest.approx(2e-5) and errors[1] == pytest.approx(0.0, abs=1e-15)


def test_a_run_that_never_arrives_has_no_inspection_time():
    ref = path()[:25]
    m = compute_metrics(trajectory(ref))
    assert m['inspection_time_s'] is None
    assert m['points_reached'] == 2


def test_limit_ratios_are_the_plant_ones_and_target_ratios_are_not_limits():
    assert set(RATIO_KEYS) <= set(METRIC_KEYS) and set(TARGET_RATIO_KEYS) <= set(METRIC_KEYS)
    assert not set(RATIO_KEYS) & set(TARGET_RATIO_KEYS)


def test_a_plant_acceleration_peak_inside_ticks_is_a_violation_the_target_hides():
    # the target's acceleration is within the limit, the plant's substep peak is not
    t = trajectory(path())
    t['fine_peak_acc_mps2'][7, 0] = 140.0
    m = compute_metrics(t)
    assert m['max_fine_accel_ratio'] == pytest.approx(1.4)
    assert m['target_fine_accel_ratio'] == pytest.approx(0.5)


def test_position_peak_bound_covers_an_exact_motion_between_ticks():
    # y = 0.5 a (t - t0)^2 with the apex inside a tick: the tick values miss the apex
    a, tf = -100.0, 1e-3
    t_fine = np.linspace(0.0, 10 * tf, 10001)
    y = 0.002 + 0.5 * a * (t_fine - 4.5 * tf) ** 2
    ticks = y[::1000]
    pos = np.stack([ticks, np.zeros_like(ticks)], axis=1)
    bound = position_peaks_m(pos, np.full(pos.shape, abs(a)), tf)
    assert bound[:, 0].max() >= np.abs(y).max()
    assert np.abs(ticks).max() < np.abs(y).max()


def test_peaks_inside_ticks_from_tick_states_match_the_plants_of_the_run():
    # a closed-loop run records the plants' substep peaks; re-simulating each tick from its
    # start state and held inputs (what `report` does for a recording) gives the same peaks
    import warnings
    from pathlib import Path
    from dualstage_common.pattern import Pattern
    from dualstage_sim.closed_loop import run
    from dualstage_sim.metrics import plant_peaks_inside_ticks
    from dualstage_sim.scenario import Scenario
    root = Path(__file__).resolve().parent.parent
    scenario = Scenario.from_yaml(root / 'config' / 'default.yaml')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        result = run(scenario, Pattern.from_points([(0.0, 0.0), (0.004, 0.002)]),
                     progress=False)
    traj = result.trajectory
    peaks = plant_peaks_inside_ticks(scenario.plant, traj, scenario.sim.substeps)
    for key, value in peaks.items():
        np.testing.assert_allclose(value, traj[key], rtol=1e-9, atol=1e-12, err_msg=key)
    # and they are above the tick samples somewhere (the motion inside ticks matters)
    assert np.max(peaks['fine_peak_acc_mps2'] - np.abs(traj['fine_acc_mps2'])) > 1.0
