"""
Closed-loop tests: dualstage_sim.closed_loop with the real governor, MPC, fine PID and plants.

Tolerances stated here:
- BEAM_TOL_M = sim.target_tol_m of the default scenario (10 um): the beam error
  |ref - (y_s + y_f)| at every target's arrival tick.
- Regression against tests/data/closed_loop_irregular.npz (regenerate with DUALSTAGE_REGEN=1),
  run with the MPC's QPs solved exactly (EXACT_QP: OSQP polished on the active set, residual
  tolerances 1e-10): the governor's status and ref exactly, coarse and fine positions to
  POS_ATOL_M = 1e-10 m, torques to TORQUE_ATOL_NM = 1e-7 N m, inspection time to one fine tick.
  Why not the default solver settings: they stop ADMM at residuals of 1e-6 (normalised units,
  unpolished), so each torque is only defined to a few 1e-6 N m, and which iterate meets the
  stopping rule depends on the last bits of the QP data. Those bits differ between machines:
  OpenBLAS picks its kernels by CPU (the stored file came from another x86-64; here the
  Haswell, Sandybridge and Prescott kernels give torques 3.6e-6 N m and positions 1e-8 m
  apart with the default settings). With EXACT_QP every torque is the solution of the
  polished active-set KKT system: the same three kernels agree to 1.6e-14 N m and 7e-17 m,
  and without polishing (eps 1e-10 alone, the fallback when polishing fails) to 1e-9 N m and
  2e-12 m. The tolerances are 100x (torque) and 50x (positions) that fallback spread and stay
  1000x below the smallest change the test must see (fine_pid.kp 0.5 -> 0.4 moves the fine
  stage by 0.13 um at the coarse samples, doubling mpc.q1 the coarse stage by 0.66 um and the
  torque by 1.6e-4 N m). The default settings' own trajectory is checked against limits and
  targets by the other tests here.
"""

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from dualstage_common.horizon import EventKind, GovernorStatus
from dualstage_sim.baselines import UngovernedReference
from dualstage_sim.closed_loop import load_trajectory, run
from dualstage_sim.metrics import beam_error_at_arrivals, METRIC_KEYS, RATIO_KEYS
from dualstage_sim.report_cli import report_main
from dualstage_sim.scenario import Scenario
from dualstage_sim.simulate_cli import simulate_main

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / 'config' / 'default.yaml'
GRID = ROOT / 'config' / 'patterns' / 'grid.csv'
IRREGULAR = ROOT / 'config' / 'patterns' / 'irregular.csv'
REGRESSION = Path(__file__).resolve().parent / 'data' / 'closed_loop_irregular.npz'
BEAM_TOL_M = 1e-5
EXACT_QP = {'osqp_eps_abs': 1e-10, 'osqp_eps_rel': 1e-10, 'osqp_polishing': True,
            'osqp_max_iter': 100000}
POS_ATOL_M = 1e-10
TORQUE_ATOL_NM = 1e-7


@pytest.fixture(scope='module')
def scenario():
    s = Scenario.from_yaml(DEFAULT)
    assert s.sim.target_tol_m == BEAM_TOL_M
    return s


@pytest.fixture(scope='module')
def irregular_run(scenario):
    return run(scenario, scenario.load_pattern(IRREGULAR), progress=False)


def check_limits_and_targets(result):
    m = result.metrics
    assert tuple(m) == METRIC_KEYS
    assert result.finished and not result.stalled
    for key in RATIO_KEYS:
        assert m[key] <= 1.0, (key, m[key])
    assert m['points_reached'] == m['points_total']
    assert m['inspection_time_s'] is not None
    assert m['mpc_infeasible_steps'] == 0
    errors = beam_error_at_arrivals(result.trajectory)
    assert np.all(np.isfinite(errors))
    assert errors.max() <= BEAM_TOL_M


def test_irregular_pattern_meets_every_limit(irregular_run):
    check_limits_and_targets(irregular_run)


@pytest.fixture(scope='module')
def grid_run(scenario):
    return run(scenario, scenario.load_pattern(GRID), progress=False)


def test_default_scenario_meets_every_limit(grid_run):
    check_limits_and_targets(grid_run)
    assert grid_run.metrics['max_coarse_speed_ratio'] < 0.5   # well under v_max,s


def test_default_scenario_keeps_the_paper_regime(grid_run, scenario):
    # The paper's regime: the fine stroke, not the coarse stage, limits the speed. With the
    # chord-form rows, per-step boxes and the look-ahead search (issue 13) no cruise cap is
    # set: ref stays far below v_max,s, and every slowdown names the first condition that
    # failed (eq. 19 or Prop. 1).
    causes = [e.cause for e in grid_run.events if e.kind == EventKind.SLOWDOWN]
    assert all('eq. 19' in c or 'reachability' in c for c in causes), causes
    assert scenario.governor.cruise_cap_factor == 0.0
    v_max = np.array([c.v_max_mps for c in scenario.plant.coarse])
    speed = np.abs(grid_run.trajectory.ref_vel_mps).max(axis=0)
    assert np.all(speed < 0.5 * v_max), (speed, v_max)
    assert grid_run.metrics['max_coarse_speed_ratio'] < 0.5


def test_loop_order_and_hold(irregular_run, scenario):
    traj = irregular_run.trajectory
    nf = scenario.plant.timing.nf
    steps = len(traj.step_k)
    assert len(traj.t_s) == steps * nf
    np.testing.assert_array_equal(traj.step_k, np.arange(steps))
    torque = traj.torque_nm.reshape(steps, nf, 2)
    assert np.all(torque == torque[:, :1, :])          # torque held over each period (ZOH)
    # The run starts at rest on P(0), the beam on it, and ends FINISHED on the last target.
    np.testing.assert_array_equal(traj.coarse_pos_m[0], traj.targets_m[0])
    assert traj.governor_status[-1] == int(GovernorStatus.FINISHED)
    np.testing.assert_allclose(traj.ref_pos_m[-1], traj.targets_m[-1], atol=1e-12)


def test_without_governor_the_fine_stroke_is_exceeded(scenario):
    # Baseline (c): the unslowed ref, FIR-split, tracked by the MPC without the stroke rows.
    pattern = scenario.load_pattern(IRREGULAR)
    result = run(scenario, pattern, progress=False,
                 reference=UngovernedReference(scenario.plant, scenario.governor, pattern))
    # the fine target ref - y_s leaves the stroke (1.92x); the stage itself does not, since
    # the fine loop's braking envelope (dualstage_fine.stroke_brake) stops it inside
    assert result.metrics['target_fine_stroke_ratio'] > 1.0
    assert result.metrics['max_fine_stroke_ratio'] <= 1.0


@pytest.fixture(scope='module')
def exact_qp_run(scenario):
    assert scenario.mpc.solver == 'osqp'
    exact = dataclasses.replace(scenario, mpc=dataclasses.replace(scenario.mpc, **EXACT_QP))
    return run(exact, exact.load_pattern(IRREGULAR), progress=False)


def _decimated(traj, nf):
    keys = ('ref_pos_m', 'coarse_pos_m', 'coarse_vel_mps', 'fine_pos_m', 'torque_nm')
    return {k: getattr(traj, k)[::nf] for k in keys}


def test_regression_against_stored_trajectory(exact_qp_run, scenario):
    nf = scenario.plant.timing.nf
    now = _decimated(exact_qp_run.trajectory, nf)
    now['inspection_time_s'] = np.array(exact_qp_run.metrics['inspection_time_s'])
    now['governor_status'] = exact_qp_run.trajectory.governor_status
    if os.environ.get('DUALSTAGE_REGEN') == '1':
        REGRESSION.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(REGRESSION, **now)
        pytest.skip(f'regenerated {REGRESSION}')
    assert REGRESSION.exists(), 'no stored trajectory: run with DUALSTAGE_REGEN=1 once'
    with np.load(REGRESSION) as data:
        ref = {k: data[k] for k in data.files}
    assert ref['coarse_pos_m'].shape == now['coarse_pos_m'].shape
    np.testing.assert_array_equal(now['governor_status'], ref['governor_status'])
    # the governor reads no measurement: its ref does not depend on the QP solutions
    np.testing.assert_allclose(now['ref_pos_m'], ref['ref_pos_m'], rtol=0, atol=1e-12)
    for key in ('coarse_pos_m', 'fine_pos_m'):
        np.testing.assert_allclose(now[key], ref[key], rtol=0, atol=POS_ATOL_M, err_msg=key)
    np.testing.assert_allclose(now['torque_nm'], ref['torque_nm'], rtol=0, atol=TORQUE_ATOL_NM)
    assert abs(float(now['inspection_time_s']) - float(ref['inspection_time_s'])) <= \
        scenario.plant.timing.tf_s * 1.0001


def test_regression_tolerances_see_the_smallest_change(exact_qp_run, scenario):
    # The tolerances above must not hide a real change: the MPC's torque weight r 10 % higher
    # moves the coarse stage by micrometres, far above POS_ATOL_M. (The fine loop is exact
    # at the tick, so its gains no longer move the stage.)
    mpc = dataclasses.replace(scenario.mpc, r=1.1 * scenario.mpc.r, **EXACT_QP)
    exact = dataclasses.replace(scenario, mpc=mpc)
    changed = run(exact, exact.load_pattern(IRREGULAR), progress=False)
    nf = scenario.plant.timing.nf
    moved = np.abs(changed.trajectory.coarse_pos_m[::nf]
                   - exact_qp_run.trajectory.coarse_pos_m[::nf]).max()
    assert moved > 100 * POS_ATOL_M


def test_simulate_and_report_clis(tmp_path, capsys):
    out = tmp_path / 'run'
    status = simulate_main(['--params', str(DEFAULT), '--pattern', str(IRREGULAR),
                            '--out', str(out), '--no-progress'])
    printed = capsys.readouterr().out
    assert status == 0
    assert '"inspection_time_s"' in printed
    assert (out / 'metrics.json').exists() and (out / 'trajectory.npz').exists()
    traj = load_trajectory(out)
    assert traj.coarse_pos_m.shape[1] == 2
    assert report_main([str(out), '--out', str(tmp_path / 'rep')]) == 0
    pngs = sorted(p.name for p in (tmp_path / 'rep').glob('*.png'))
    assert pngs == ['coarse_limits_x.png', 'coarse_limits_y.png', 'fine_stroke.png',
                    'tracking_x.png', 'tracking_y.png', 'xy_path.png']
    assert all((tmp_path / 'rep' / p).stat().st_size > 10000 for p in pngs)
    # --no-plots: the same metrics.json, nothing else (the graph tests that read only the
    # metrics or the verdict pass it to bringup: ~3 s of CPU less per run)
    assert report_main([str(out), '--out', str(tmp_path / 'metrics_only'), '--no-plots']) == 0
    assert sorted(p.name for p in (tmp_path / 'metrics_only').iterdir()) == ['metrics.json']
    assert (tmp_path / 'metrics_only' / 'metrics.json').read_text() == \
        (tmp_path / 'rep' / 'metrics.json').read_text()


def test_simulate_refuses_bad_inputs(tmp_path, capsys):
    bad = tmp_path / 'bad.csv'
    bad.write_text('x,y\n0,0\n9,0\n')
    assert simulate_main(['--params', str(DEFAULT), '--pattern', str(bad),
                          '--out', str(tmp_path / 'o')]) == 2
    assert 'row 3' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        simulate_main(['--help'])
