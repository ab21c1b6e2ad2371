"""Tests of the coarse MPC: closed loop, statuses and the safe action (dualstage_mpc.mpc)."""

import dataclasses
from pathlib import Path
import re
import subprocess
import sys

import numpy as np
import pytest

from dualstage_common.horizon import AxisHorizon, CoarseHorizon
from dualstage_common.params import ParamError
from dualstage_common.plant_config import AxisPair, CoarseAxisConfig, TimingConfig
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.mpc import CoarseMpc, DualAxisMpc, MpcStatus, SafeAction, tightened
from dualstage_mpc.solver import SolveResult, SolverStatus
from mpc_reference import make_reference

AXIS = CoarseAxisConfig()
SOLVERS = ('osqp', 'pqp')
ROOT = Path(__file__).resolve().parent.parent


def timing(n):
    """Return the default timing with horizon N = n."""
    return TimingConfig(horizon_n=n)


def closed_loop(mpc, ref, steps, x0):
    """Run the MPC on the exact plant for `steps` steps; return states, inputs and results."""
    n = mpc.n
    x = np.empty((steps + 1, 2))
    x[0] = x0
    u = np.empty(steps)
    results = []
    for k in range(steps):
        res = mpc.solve(x[k], ref.horizon(k, n))
        results.append(res)
        u[k] = res.u_nm
        x[k + 1] = mpc.a @ x[k] + mpc.b * u[k]
    return x, u, results


def has_active_row(mpc, x0, horizon, plan_u):
    """Return True if some row of the plan is within 1e-6 (normalised) of its bound."""
    # the bounds the solver gets: every row tightened by feas_tol (mpc.tightened)
    p = tightened(mpc.qp.parameters(x0, horizon), mpc.cfg.feas_tol)
    rows = mpc.qp.rows(x0, plan_u)
    return bool(np.min(np.minimum(rows - p.lo, p.hi - rows)) < 1e-6)


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_closed_loop_of_1000_steps_is_always_feasible_and_within_limits(solver_name):
    n = 40
    steps = 1000
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    # a reference feasible by construction (Prop. 1 chain, eq. 19), the target ys_bar offset
    # from it by up to 4 mm so that output and terminal rows become active, and a start off
    # the centre of box(0)
    ref = make_reference(AXIS, mpc.timing.ts_s, steps + n + 2, 21, ys_offset_m=0.004)
    x0 = ref.x_true[0] + (0.002, -0.03)
    x, u, results = closed_loop(mpc, ref, steps, x0)
    statuses = np.array([int(r.status) for r in results])
    # never infeasible, never an error; OSQP always converges. PQP may hit its iteration cap
    # (2000, about one Ts) on a few hard steps: then the shifted plan is applied, which is
    # feasible, so the limits below still hold
    assert np.all((statuses == MpcStatus.SOLVED) | (statuses == MpcStatus.MAX_ITER))
    capped = statuses == MpcStatus.MAX_ITER
    assert capped.sum() <= (0 if solver_name == 'osqp' else 0.02 * steps), capped.sum()
    assert all(r.safe_action == SafeAction.SHIFTED_PLAN for r, c in zip(results, capped) if c)
    active = sum(has_active_row(mpc, x[k], ref.horizon(k, n), r.plan_u)
                 for k, r in enumerate(results))
    assert active > 50          # the test exercises constraints, not just tracking
    tol = MpcConfig().feas_tol
    assert np.max(np.abs(u)) <= AXIS.u_max_nm * (1.0 + 1e-12)                 # (5b)
    assert np.max(np.abs(x[:, 0])) <= AXIS.stroke_m * (1.0 + tol)             # (5a)
    assert np.max(np.abs(x[:, 1])) <= AXIS.v_max_mps * (1.0 + tol)
    # fine stroke at the samples: |y_s(m) - ref_max/min(m)|, (m+1) <= d (rows 25f-25i)
    d = ref.stroke_bound_m
    y = x[1:steps + 1, 0]
    m = np.arange(1, steps + 1)
    for bound in (ref.ref_max, ref.ref_min):
        assert np.max(np.abs(y - bound[m]) - d) <= tol * AXIS.stroke_m
        assert np.max(np.abs(y - bound[m + 1]) - d) <= tol * AXIS.stroke_m


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_result_fields(solver_name):
    n = 10
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    ref = make_reference(AXIS, 0.025, 40, 5)
    res = mpc.solve(ref.x_true[0], ref.horizon(0, n))
    assert res.status == MpcStatus.SOLVED and res.solved
    assert res.safe_action == SafeAction.NONE
    assert res.plan_u.shape == (n,) and res.plan_x.shape == (n + 1, 2)
    assert res.u_nm == res.plan_u[0]
    np.testing.assert_array_equal(res.plan_x[0], ref.x_true[0])
    np.testing.assert_allclose(res.plan_x[1], mpc.a @ ref.x_true[0] + mpc.b * res.u_nm,
                               rtol=1e-12, atol=1e-15)
    assert res.solve_time_s > 0.0 and res.iterations >= 0
    assert 0.0 <= res.max_violation <= MpcConfig().feas_tol
    assert res.cost == pytest.approx(mpc.qp.cost(mpc.qp.parameters(ref.x_true[0],
                                                                   ref.horizon(0, n)),
                                                 res.plan_u))


def empty_interval(h):
    """Return h with period k+3's ref spread wider than 2 d: no y(k+2), y(k+3) fits."""
    rmax = h.ref_max_m.copy()
    rmax[2] = h.ref_min_m[2] + 2.5 * h.stroke_bound_m
    return dataclasses.replace(h, ref_max_m=rmax)


def unreachable(h):
    """Return h with a terminal velocity no plan reaches (intervals stay non-empty)."""
    terminal = h.terminal.copy()
    terminal[1] += 0.5
    return dataclasses.replace(h, terminal=terminal)


@pytest.mark.parametrize('solver_name', SOLVERS)
@pytest.mark.parametrize('spoil', [empty_interval, unreachable])
def test_infeasible_reference_applies_the_shifted_plan(solver_name, spoil):
    n = 20
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    ref = make_reference(AXIS, 0.025, 80, 8, ys_offset_m=0.002)
    x = ref.x_true[0].copy()
    for k in range(5):
        res = mpc.solve(x, ref.horizon(k, n))
        assert res.status == MpcStatus.SOLVED
        x = mpc.a @ x + mpc.b * res.u_nm
    plan = res.plan_u
    bad = mpc.solve(x, spoil(ref.horizon(5, n)))
    assert bad.status == MpcStatus.INFEASIBLE
    assert bad.safe_action == SafeAction.SHIFTED_PLAN
    assert bad.u_nm == plan[1]                         # the torque the last plan had for k
    np.testing.assert_array_equal(bad.plan_u[:n - 1], plan[1:])
    assert abs(bad.plan_u[-1]) <= AXIS.u_max_nm
    # a second failure shifts the same plan again
    x = mpc.a @ x + mpc.b * bad.u_nm
    worse = mpc.solve(x, spoil(ref.horizon(6, n)))
    assert worse.status == MpcStatus.INFEASIBLE and worse.u_nm == plan[2]
    # and the next feasible step solves again
    x = mpc.a @ x + mpc.b * worse.u_nm
    assert mpc.solve(x, ref.horizon(7, n)).status == MpcStatus.SOLVED


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_infeasible_first_step_brakes(solver_name):
    n = 10
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    x0 = np.array([0.0, 0.3])                  # moving at 0.3 m/s
    h = AxisHorizon(ys_bar_m=np.zeros(n), ref_max_m=np.zeros(n + 1),
                    ref_min_m=np.full(n + 1, -0.05), terminal=np.zeros(2), delta_pos_m=0.003,
                    delta_vel_mps=0.05, stroke_bound_m=0.02)
    res = mpc.solve(x0, h)
    assert res.status == MpcStatus.INFEASIBLE          # ref spread 50 mm > 2 d = 40 mm
    assert res.safe_action == SafeAction.BRAKE
    assert res.u_nm == -AXIS.u_max_nm                   # full torque against the motion
    # the braking plan brings the stage to rest and keeps it there
    assert abs(res.plan_x[-1, 1]) < 1e-12
    assert np.all(np.diff(np.abs(res.plan_x[:, 1])) <= 1e-15)


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_iteration_limit_applies_the_safe_action(solver_name):
    n = 20
    cfg = MpcConfig(solver=solver_name, osqp_max_iter=1, pqp_max_iter=1)
    mpc = CoarseMpc(AXIS, timing(n), cfg)
    ref = make_reference(AXIS, 0.025, 60, 9, ys_offset_m=0.01)
    res = mpc.solve(ref.x_true[0] + (0.002, 0.0), ref.horizon(0, n))
    assert res.status == MpcStatus.MAX_ITER
    assert res.safe_action == SafeAction.BRAKE


@pytest.mark.parametrize('solver_name', SOLVERS)
@pytest.mark.parametrize('field,value', [('terminal', np.array([np.nan, 0.0])),
                                         ('ys_bar_m', None), ('stroke_bound_m', np.inf)])
def test_non_finite_data_is_an_error_with_the_safe_action(solver_name, field, value):
    n = 10
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    ref = make_reference(AXIS, 0.025, 40, 2)
    first = mpc.solve(ref.x_true[0], ref.horizon(0, n))
    h = ref.horizon(1, n)
    if value is None:
        value = h.ys_bar_m.copy()
        value[4] = np.nan
    bad = mpc.solve(ref.x_true[1], dataclasses.replace(h, **{field: value}))
    assert bad.status == MpcStatus.ERROR
    assert bad.safe_action == SafeAction.SHIFTED_PLAN and bad.u_nm == first.plan_u[1]
    nan_state = mpc.solve(np.array([np.nan, 0.0]), ref.horizon(2, n))
    assert nan_state.status == MpcStatus.ERROR and np.isfinite(nan_state.u_nm)


class _LyingSolver:
    """A solver that reports SOLVED for a plan violating the torque limit."""

    def __init__(self, n):
        self.n = n

    def update(self, params):
        pass

    def warm_start(self):
        pass

    def cold_start(self):
        pass

    def solve(self):
        return SolveResult(SolverStatus.SOLVED, np.full(self.n, 0.3), 1, 1e-6)


def test_a_solved_plan_failing_the_row_check_is_not_applied():
    n = 10
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig())
    ref = make_reference(AXIS, 0.025, 40, 3)
    mpc.solver = _LyingSolver(n)
    res = mpc.solve(ref.x_true[0], ref.horizon(0, n))
    assert res.status == MpcStatus.SAFE_ACTION
    assert res.safe_action == SafeAction.BRAKE


def test_reset_forgets_the_plan():
    n = 10
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig())
    ref = make_reference(AXIS, 0.025, 40, 3)
    mpc.solve(ref.x_true[0], ref.horizon(0, n))
    mpc.reset()
    res = mpc.solve(ref.x_true[1], empty_interval(ref.horizon(1, n)))
    assert res.safe_action == SafeAction.BRAKE


def test_dual_axis_mpc_solves_each_axis_with_its_own_parameters():
    n = 10
    axes = AxisPair(AXIS, CoarseAxisConfig(inertia_kg=45.0, damping_nspm=10.0))
    dual = DualAxisMpc(axes, timing(n), MpcConfig())
    ref_x = make_reference(axes.x, 0.025, 40, 4)
    ref_y = make_reference(axes.y, 0.025, 40, 5)
    horizon = CoarseHorizon(k=0, x=ref_x.horizon(0, n), y=ref_y.horizon(0, n))
    x0 = np.array([ref_x.x_true[0], ref_y.x_true[0]])
    both = dual.solve(x0, horizon)
    for i, (axis, ref) in enumerate(((axes.x, ref_x), (axes.y, ref_y))):
        alone = CoarseMpc(axis, timing(n), MpcConfig()).solve(x0[i], ref.horizon(0, n))
        assert both[i].status == alone.status == MpcStatus.SOLVED
        np.testing.assert_allclose(both[i].plan_u, alone.plan_u, rtol=0.0, atol=1e-15)
    assert not np.allclose(dual.axes.x.b, dual.axes.y.b)
    dual.reset()


def test_horizon_of_the_wrong_length_is_rejected():
    mpc = CoarseMpc(AXIS, timing(10), MpcConfig())
    ref = make_reference(AXIS, 0.025, 40, 3)
    with pytest.raises(ValueError):
        mpc.solve(ref.x_true[0], ref.horizon(0, 12))


def test_status_values_match_the_coarse_command_message():
    text = (ROOT / 'dualstage_msgs' / 'msg' / 'CoarseCommand.msg').read_text()
    constants = dict(re.findall(r'^uint8 STATUS_(\w+)=(\d+)', text, flags=re.M))
    assert {name: int(v) for name, v in constants.items()} == \
        {s.name: s.value for s in MpcStatus}


def test_config_from_params_and_validation():
    cfg = MpcConfig.from_params({'mpc.solver': 'pqp', 'mpc.q1': 2.0e5, 'other.x': 1})
    assert cfg.solver == 'pqp' and cfg.q1 == 2.0e5 and cfg.r == MpcConfig().r
    assert set(MpcConfig.keys()) == {f'mpc.{f.name}' for f in dataclasses.fields(MpcConfig)}
    with pytest.raises(ParamError, match='solver'):
        MpcConfig.from_params({'mpc.solver': 'cvxpy'})
    with pytest.raises(ParamError, match='q1'):
        MpcConfig(q1=0.0)
    with pytest.raises(ParamError, match='pqp_max_iter'):
        MpcConfig(pqp_max_iter=0)
    with pytest.raises(ParamError, match='warm_start'):
        MpcConfig(warm_start=1)


def test_cores_import_without_rclpy():
    code = ('import sys\n'
            'sys.modules["rclpy"] = None\n'      # any import of rclpy now raises
            'import dualstage_mpc.mpc, dualstage_mpc.qp, dualstage_mpc.osqp_solver\n'
            'import dualstage_mpc.pqp_solver, dualstage_mpc.config, dualstage_mpc.solver\n'
            'import dualstage_common.coarse_model\n'
            'assert "rclpy" not in [m for m in sys.modules if sys.modules[m] is not None]\n')
    paths = [str(ROOT / p) for p in ('dualstage_common', 'dualstage_mpc')]
    env = {'PYTHONPATH': ':'.join(paths)}
    subprocess.run([sys.executable, '-c', code], check=True, env=env)


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_closed_loop_with_the_governor_keeps_ref_within_the_fine_stroke(solver_name):
    """
    Run the governor's grid pattern with the MPC on the exact plant, sub-stepped at Tf.

    End to end: every step solves (the governor's reference is feasible), and |ref - y_s|
    stays within d_max,f at every fine tick, the guarantee of Sections 3-4.
    """
    governor_mod = pytest.importorskip('dualstage_governor.governor')
    from dualstage_common.params import load_params_yaml
    from dualstage_common.pattern import load_pattern_csv
    from dualstage_common.plant_config import PlantConfig
    from dualstage_governor.config import GovernorConfig
    from dualstage_common.coarse_model import discretize

    flat = load_params_yaml(ROOT / 'config' / 'default.yaml')
    plant = PlantConfig.from_params(flat)
    gcfg = GovernorConfig.from_params(flat)
    pattern = load_pattern_csv(ROOT / 'config' / 'patterns' / 'grid.csv',
                               governor_mod.pattern_reach_m(plant, gcfg))
    gov = governor_mod.Governor(plant, gcfg, pattern)
    mpc = DualAxisMpc(plant.coarse, plant.timing, MpcConfig(solver=solver_name))
    fine_steps = [discretize(c, plant.timing.tf_s) for c in plant.coarse]
    step = gov.step()
    x = np.array([[step.ref_pos_m[0, 0], 0.0], [step.ref_pos_m[0, 1], 0.0]])
    worst = np.zeros(2)
    k = 0
    while not step.finished:
        assert k < 3000
        results = mpc.solve(x, step.horizon)
        for i in range(2):
            assert results[i].status == MpcStatus.SOLVED, (k, i, results[i].status)
            a_f, b_f = fine_steps[i]
            xi = x[i].copy()
            for j in range(plant.timing.nf):          # ticks k Nf + j of period [k Ts, (k+1) Ts]
                gap = abs(step.ref_pos_m[j, i] - xi[0]) / plant.fine[i].stroke_m
                worst[i] = max(worst[i], gap)
                xi = a_f @ xi + b_f * results[i].u_nm
            x[i] = mpc.axes[i].a @ x[i] + mpc.axes[i].b * results[i].u_nm
            np.testing.assert_allclose(x[i], xi, rtol=0.0, atol=1e-12)   # Nf ticks = one Ts
        step = gov.step()
        k += 1
    assert k > 300                         # the whole grid ran (about 430 steps, 10.8 s)
    assert np.all(worst <= 1.0), worst
    assert np.all(worst > 0.1), worst      # the check is not vacuous: ref leaves y_s


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_an_applied_plan_meets_every_row_exactly(solver_name):
    # issue 16.7: the solver's tolerance is spent inside the rows (tightened by feas_tol), so
    # every plan applied as SOLVED has zero violation of the untightened rows, terminal box
    # included, as Proposition 1 assumes
    n = 40
    mpc = CoarseMpc(AXIS, timing(n), MpcConfig(solver=solver_name))
    ref = make_reference(AXIS, mpc.timing.ts_s, 300 + n + 2, 7, ys_offset_m=0.004)
    x, u, results = closed_loop(mpc, ref, 300, ref.x_true[0] + (0.002, -0.03))
    solved = [(k, r) for k, r in enumerate(results) if r.status == MpcStatus.SOLVED]
    assert len(solved) > 250
    for k, r in solved:
        p = mpc.qp.parameters(x[k], ref.horizon(k, n))
        assert np.max(mpc.qp.violation(p, r.plan_u)) == 0.0
        box = ref.horizon(k, n)
        assert abs(r.plan_x[n, 0] - box.terminal[0]) <= box.delta_pos_m
        assert abs(r.plan_x[n, 1] - box.terminal[1]) <= box.delta_vel_mps


def test_tightened_rows_shrink_by_the_tolerance_and_a_narrow_row_to_its_middle():
    from dualstage_mpc.qp import QpParameters
    p = QpParameters(np.zeros(3), np.array([-1.0, 0.2, 0.5]), np.array([1.0, 0.2 + 1e-6, 0.6]))
    t = tightened(p, 1e-5)
    np.testing.assert_allclose(t.lo, [-1.0 + 1e-5, 0.2 + 5e-7, 0.5 + 1e-5])
    np.testing.assert_allclose(t.hi, [1.0 - 1e-5, 0.2 + 5e-7, 0.6 - 1e-5])
