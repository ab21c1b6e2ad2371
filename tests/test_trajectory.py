"""The typed trajectory record (dualstage_sim.trajectory): build, save, load, refuse."""

from pathlib import Path

import numpy as np
import pytest

from dualstage_common.pattern import Pattern
from dualstage_sim.scenario import Scenario
from dualstage_sim.trajectory import fine_accelerations_mps2, load_trajectory, TICK_CHANNELS
from dualstage_sim.trajectory import Trajectory, TrajectoryBuilder, TrajectoryError

DEFAULT = Path(__file__).resolve().parent.parent / 'config' / 'default.yaml'
REGRESSION = Path(__file__).resolve().parent / 'data' / 'closed_loop_irregular.npz'


@pytest.fixture(scope='module')
def scenario():
    return Scenario.from_yaml(DEFAULT)


def built(scenario, steps=2):
    nf = scenario.plant.timing.nf
    b = TrajectoryBuilder()
    rng = np.random.default_rng(3)
    for k in range(steps):
        b.add_step(step_k=k, governor_status=k % 3, speed_scale=0.5, mpc_ok=(True, k == 0),
                   mpc_iterations=(k, 2), mpc_solve_s=(1e-3, 2e-3), step_compute_s=1e-3,
                   stroke_bound_m=(8e-3, 8e-3), ys_bar_next_m=(0.1 * k, 0.0))
        for _ in range(nf):
            b.add_tick(**{c: tuple(rng.normal(size=2)) for c in TICK_CHANNELS})
    pattern = Pattern(targets_m=np.array([[0.0, 0.0], [0.01, 0.02]]),
                      dwell_s=np.array([0.0, 0.1]))
    return b, pattern


def test_builder_gives_named_arrays_of_the_right_shapes(scenario):
    b, pattern = built(scenario)
    traj = b.build(scenario, pattern)
    n = 2 * scenario.plant.timing.nf
    assert traj.ticks == n and traj.torque_nm.shape == (n, 2)
    np.testing.assert_allclose(traj.t_s, np.arange(n) * scenario.plant.timing.tf_s)
    assert traj.mpc_ok.dtype == bool and traj.mpc_ok.tolist() == [[True, True], [True, False]]
    assert traj.step_k.tolist() == [0, 1] and traj.mpc_iterations.dtype.kind == 'i'
    assert traj.fine_stroke_m.tolist() == [f.stroke_m for f in scenario.plant.fine]
    assert traj.ts_s == scenario.plant.timing.ts_s and isinstance(traj.status_slowed, int)
    with pytest.raises(TypeError, match='fine_cmd_m'):
        b.add_tick(**{c: (0.0, 0.0) for c in TICK_CHANNELS if c != 'fine_cmd_m'})
    b.keep_steps(1, scenario.plant.timing.nf)
    assert b.build(scenario, pattern).ticks == scenario.plant.timing.nf


def test_save_and_load_round_trip(scenario, tmp_path):
    b, pattern = built(scenario)
    traj = b.build(scenario, pattern)
    traj.save(tmp_path / 'trajectory.npz')
    back = load_trajectory(tmp_path)                       # a folder holding one
    for name in Trajectory.FIELDS:
        a, c = np.asarray(getattr(traj, name)), np.asarray(getattr(back, name))
        assert a.dtype == c.dtype and np.array_equal(a, c), name


def test_a_file_missing_a_field_or_with_a_wrong_shape_is_refused(scenario, tmp_path):
    b, pattern = built(scenario)
    arrays = b.build(scenario, pattern).arrays()
    del arrays['fine_cmd_m']
    np.savez(tmp_path / 'cut.npz', **arrays)
    with pytest.raises(TrajectoryError, match=r'cut\.npz: missing fine_cmd_m'):
        load_trajectory(tmp_path / 'cut.npz')
    arrays = b.build(scenario, pattern).arrays()
    arrays['torque_nm'] = arrays['torque_nm'][:-1]
    np.savez(tmp_path / 'short.npz', **arrays)
    with pytest.raises(TrajectoryError, match=r'short\.npz: torque_nm: shape'):
        load_trajectory(tmp_path / 'short.npz')


def test_sampled_peaks_replace_only_the_peaks(scenario):
    b, pattern = built(scenario)
    traj = b.build(scenario, pattern)
    sampled = traj.with_sampled_peaks()
    np.testing.assert_array_equal(sampled.fine_peak_acc_mps2, np.abs(traj.fine_acc_mps2))
    np.testing.assert_array_equal(sampled.coarse_peak_speed_mps, np.abs(traj.coarse_vel_mps))
    assert sampled.torque_nm is traj.torque_nm


def test_fine_acceleration_is_eq_6(scenario):
    axes = tuple(scenario.plant.fine)
    w = [a.omega_radps for a in axes]
    got = fine_accelerations_mps2(axes, (1e-3, -2e-3), (0.1, 0.2), (2e-3, 0.0))
    want = [w[0] ** 2 * (2e-3 - 1e-3) - 2 * axes[0].zeta * w[0] * 0.1,
            w[1] ** 2 * (0.0 + 2e-3) - 2 * axes[1].zeta * w[1] * 0.2]
    np.testing.assert_allclose(got, want, rtol=1e-15)


def test_the_stored_regression_file_still_loads():
    with np.load(REGRESSION) as data:
        assert {'coarse_pos_m', 'fine_pos_m', 'torque_nm', 'governor_status'} <= set(data.files)
        assert data['coarse_pos_m'].shape[1] == 2
