"""
Tests of the two QP solvers behind the one contract (osqp_solver, pqp_solver, solver).

Every solver test runs over both solvers. Tolerances (with the default MpcConfig):
- rows: every row of (25) within feas_tol = 1e-5 of its limit (u_max, d_max,s, v_max);
- first input: the strong-convexity bound |du0| <= u_max sqrt(2 g [H^-1]_00) of a plan whose
  cost is within g = 1e-6 max(1, J) of the optimum (the solvers' relative tolerance);
- cost: |dJ| <= sum |lambda_i| tol_i + 1e-5 max(1, J): the cost change a row violation of
  tol_i can buy (the reference's multipliers lambda) plus a relative suboptimality of 1e-5
  (OSQP's relative tolerance 1e-6 applies to its internally scaled residuals, not to J).
"""

import dataclasses

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import osqp
import pytest

from dualstage_common.horizon import AxisHorizon
from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_common.coarse_model import discretize
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.osqp_solver import map_status
from dualstage_mpc.pqp_solver import PqpSolver
from dualstage_mpc.qp import CoarseQp
from dualstage_mpc.solver import SolverStatus
from dualstage_mpc.solver_factory import make_solver
from mpc_reference import condensed_by_simulation, make_reference, reference_solution

AXIS = CoarseAxisConfig()
TS_S = 0.025
A, B = discretize(AXIS, TS_S)
SOLVERS = ('osqp', 'pqp')
GAP_REL = 1e-6


def solve_once(solver_name, n, x0, horizon, **overrides):
    """Return (qp, params, result) of a cold solve."""
    cfg = MpcConfig(solver=solver_name, **overrides)
    qp = CoarseQp(A, B, n, AXIS, cfg)
    solver = make_solver(qp, cfg)
    params = qp.parameters(x0, horizon)
    solver.update(params)
    solver.cold_start()
    return qp, params, solver.solve()


def u0_tolerance_nm(qp, cost):
    """Return u_max sqrt(2 g [H^-1]_00), g = GAP_REL max(1, J) (module docstring)."""
    hinv00 = np.linalg.inv(qp.hess)[0, 0]
    return AXIS.u_max_nm * np.sqrt(2.0 * GAP_REL * max(1.0, cost) * hinv00)


def random_instance(seed, n, offset_m):
    """Return (x0, horizon): a feasible QP (inside a Prop.-1 chain of boxes) with a target."""
    rng = np.random.default_rng(seed)
    ref = make_reference(AXIS, TS_S, 120 + n, seed, ys_offset_m=offset_m)
    k = int(rng.integers(0, 118))
    x0 = ref.x_true[k] + rng.uniform(-1.0, 1.0, 2) * (ref.delta_pos_m, ref.delta_vel_mps)
    return x0, ref.horizon(k, n)


def unmerged_row_violations(x0, horizon, u_nm):
    """Return the largest violation of each row family of (25), unmerged, normalised."""
    n = horizon.horizon_n
    x = [np.asarray(x0, dtype=float)]
    for u in u_nm:
        x.append(A @ x[-1] + B * u)
    x = np.array(x)
    y, v = x[1:, 0], x[1:, 1]
    d = horizon.stroke_bound_m
    out = {'25d': np.max(np.abs(u_nm) - AXIS.u_max_nm) / AXIS.u_max_nm,
           '25e_pos': np.max(np.abs(y) - AXIS.stroke_m) / AXIS.stroke_m,
           '25e_vel': np.max(np.abs(v) - AXIS.v_max_mps) / AXIS.v_max_mps,
           '25f': np.max(np.abs(y - horizon.ref_max_m[:n]) - d) / AXIS.stroke_m,
           '25g': np.max(np.abs(y - horizon.ref_max_m[1:]) - d) / AXIS.stroke_m,
           '25h': np.max(np.abs(y - horizon.ref_min_m[:n]) - d) / AXIS.stroke_m,
           '25i': np.max(np.abs(y - horizon.ref_min_m[1:]) - d) / AXIS.stroke_m,
           '25j_pos': (abs(y[-1] - horizon.terminal[0]) - horizon.delta_pos_m) / AXIS.stroke_m,
           '25j_vel': (abs(v[-1] - horizon.terminal[1]) - horizon.delta_vel_mps)
           / AXIS.v_max_mps}
    return out


@pytest.mark.parametrize('solver_name', SOLVERS)
@pytest.mark.parametrize('n', [5, 20, 40])
def test_without_active_rows_the_solution_is_least_squares(solver_name, n):
    rng = np.random.default_rng(n)
    x0 = np.array([0.01, 0.02])
    ys = 0.01 + 0.004 * np.sin(np.arange(1, n + 1) * 0.2) + rng.uniform(-1e-3, 1e-3, n)
    h = AxisHorizon(ys_bar_m=ys, ref_max_m=np.full(n + 1, 0.01), ref_min_m=np.full(n + 1, 0.01),
                    terminal=np.array([0.01, 0.0]), delta_pos_m=0.2, delta_vel_mps=0.9,
                    stroke_bound_m=0.2)
    cfg = MpcConfig(solver=solver_name)
    # normal equations of (21), built independently by simulation
    free, gp, gv = condensed_by_simulation(A, B, n, x0)
    lhs = cfg.q1 * gp.T @ gp + cfg.q2 * gv.T @ gv + cfg.r * np.eye(n)
    rhs = cfg.q1 * gp.T @ (ys - free[:, 0]) - cfg.q2 * gv.T @ free[:, 1]
    u_ls = np.linalg.solve(lhs, rhs)
    qp, params, res = solve_once(solver_name, n, x0, h)
    # premise: nothing is active at the least-squares solution
    assert np.max(qp.violation(params, u_ls)) == 0.0
    rows = qp.rows(x0, u_ls)
    assert np.min(np.minimum(rows - params.lo, params.hi - rows)) > 0.05
    assert res.status == SolverStatus.SOLVED
    # 1e-5 u_max: OSQP's dual residual 1e-6 over lambda_min(H~) >= 2 r u_max^2 = 2, PQP's
    # floored inactive duals (1e-12 of max |h|) move U by far less
    np.testing.assert_allclose(res.u_n * AXIS.u_max_nm, u_ls, rtol=0.0,
                               atol=1e-5 * AXIS.u_max_nm)


@pytest.mark.parametrize('solver_name', SOLVERS)
@settings(derandomize=True, max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.sampled_from([5, 10, 20, 40]),
       offset_m=st.floats(0.0, 0.012))
def test_solution_matches_a_high_accuracy_reference(solver_name, seed, n, offset_m):
    x0, h = random_instance(seed, n, offset_m)
    cfg = MpcConfig()
    ref = reference_solution(AXIS, A, B, x0, h, cfg.q1, cfg.q2, cfg.r)
    qp, params, res = solve_once(solver_name, n, x0, h)
    assert res.status == SolverStatus.SOLVED
    u = res.u_n * AXIS.u_max_nm
    row_tol = cfg.feas_tol * np.concatenate((np.full(n, AXIS.u_max_nm),
                                             np.full(n, AXIS.stroke_m),
                                             np.full(n, AXIS.v_max_mps)))
    cost_tol = np.abs(ref.duals) @ row_tol + 1e-5 * max(1.0, ref.cost)
    assert abs(qp.cost(params, u) - ref.cost) <= cost_tol
    assert abs(res.objective - ref.cost) <= cost_tol
    assert abs(u[0] - ref.u_nm[0]) <= u0_tolerance_nm(qp, ref.cost)


@settings(derandomize=True, max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.sampled_from([5, 10, 20, 40]),
       offset_m=st.floats(0.0, 0.012))
def test_osqp_and_pqp_agree(seed, n, offset_m):
    x0, h = random_instance(seed, n, offset_m)
    qp, params, r_osqp = solve_once('osqp', n, x0, h)
    _, _, r_pqp = solve_once('pqp', n, x0, h)
    assert r_osqp.status == r_pqp.status == SolverStatus.SOLVED
    j_osqp = qp.cost(params, r_osqp.u_n * AXIS.u_max_nm)
    j_pqp = qp.cost(params, r_pqp.u_n * AXIS.u_max_nm)
    # each within its tolerance of the optimum: the sum of two reference tolerances
    cfg = MpcConfig()
    ref = reference_solution(AXIS, A, B, x0, h, cfg.q1, cfg.q2, cfg.r)
    row_tol = cfg.feas_tol * np.concatenate((np.full(n, AXIS.u_max_nm),
                                             np.full(n, AXIS.stroke_m),
                                             np.full(n, AXIS.v_max_mps)))
    cost_tol = np.abs(ref.duals) @ row_tol + 1e-5 * max(1.0, ref.cost)
    assert abs(j_osqp - j_pqp) <= 2.0 * cost_tol
    assert abs(r_osqp.u_n[0] - r_pqp.u_n[0]) * AXIS.u_max_nm <= 2.0 * u0_tolerance_nm(qp, ref.cost)


@pytest.mark.parametrize('solver_name', SOLVERS)
@settings(derandomize=True, max_examples=15, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.sampled_from([5, 10, 20, 40]),
       offset_m=st.floats(0.0, 0.012))
def test_plan_satisfies_every_row_of_25(solver_name, seed, n, offset_m):
    x0, h = random_instance(seed, n, offset_m)
    qp, params, res = solve_once(solver_name, n, x0, h)
    assert res.status == SolverStatus.SOLVED
    worst = unmerged_row_violations(x0, h, res.u_n * AXIS.u_max_nm)
    tol = MpcConfig().feas_tol
    assert all(v <= tol for v in worst.values()), worst


def unreachable_horizon(n):
    """
    Return a horizon with non-empty intervals whose terminal box no plan reaches from rest.

    y stays within +-10 mm (d) and v(k+N) must reach 0.85 m/s: that needs a run-up of
    v^2 / (2 a_max) = 34 mm at the full acceleration L u_max / J = 10.5 m/s^2, for any N.
    """
    zeros = np.zeros(n + 1)
    return AxisHorizon(ys_bar_m=zeros[1:], ref_max_m=zeros, ref_min_m=zeros,
                       terminal=np.array([0.0, 0.9]), delta_pos_m=0.003, delta_vel_mps=0.05,
                       stroke_bound_m=0.01)


@pytest.mark.parametrize('solver_name', SOLVERS)
@pytest.mark.parametrize('n', [5, 20])
def test_unreachable_terminal_set_is_reported_infeasible(solver_name, n):
    h = unreachable_horizon(n)
    qp, params, res = solve_once(solver_name, n, np.zeros(2), h)
    assert not params.has_empty_row()      # not infeasible by inspection: the solver must see it
    assert res.status == SolverStatus.INFEASIBLE


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_iteration_limit_gives_max_iter(solver_name):
    x0, h = random_instance(7, 20, 0.012)
    _, _, res = solve_once(solver_name, 20, x0, h, osqp_max_iter=1, pqp_max_iter=1)
    assert res.status == SolverStatus.MAX_ITER
    assert res.iterations <= 1


@pytest.mark.parametrize('solver_name', SOLVERS)
def test_warm_start_needs_no_more_iterations_than_a_cold_start(solver_name):
    n = 20
    ref = make_reference(AXIS, TS_S, 80 + n, 11, ys_offset_m=0.006)
    totals = {}
    for warm in (True, False):
        cfg = MpcConfig(solver=solver_name)
        qp = CoarseQp(A, B, n, AXIS, cfg)
        solver = make_solver(qp, cfg)
        x = ref.x_true[0].copy()
        total = 0
        for k in range(60):
            solver.update(qp.parameters(x, ref.horizon(k, n)))
            solver.warm_start() if warm else solver.cold_start()
            res = solver.solve()
            assert res.status == SolverStatus.SOLVED
            total += res.iterations
            x = A @ x + B * res.u_n[0] * AXIS.u_max_nm
        totals[warm] = total
    assert totals[True] < totals[False]


def test_osqp_warm_start_meets_the_dynamics_rows_after_the_first():
    cfg = MpcConfig(solver='osqp')
    n = 20
    ref = make_reference(AXIS, TS_S, n + 2, 5, ys_offset_m=0.002)
    qp = CoarseQp(A, B, n, AXIS, cfg)
    solver = make_solver(qp, cfg)
    solver.update(qp.parameters(ref.x_true[0], ref.horizon(0, n)))
    solver.cold_start()
    assert solver.solve().status == SolverStatus.SOLVED
    z = solver.shifted_primal()
    last = solver._last_x
    _, a_mat = qp.sparse_matrices()
    # dynamics rows x~(i+1) - A~ x~(i) - B~ u~(i): the shifted ones keep the solution's own
    # residuals (ADMM's, ~1e-10), the extrapolated last instant has none
    dyn, dyn_before = a_mat[:2 * n] @ z, a_mat[:2 * n] @ last
    np.testing.assert_allclose(dyn[2:-2], dyn_before[4:], rtol=0, atol=1e-15)
    np.testing.assert_allclose(dyn[-2:], 0.0, rtol=0, atol=1e-15)
    kept = last[3 * n - 2:] - qp.a_n @ last[3 * n - 2:] - qp.b_n * last[n - 1]
    assert np.abs(kept).max() > 1e-6        # keeping the last state would not meet the row
    # the shift: torques and states one instant earlier (the last torque kept)
    np.testing.assert_array_equal(z[:n - 1], last[1:n])
    assert z[n - 1] == last[n - 1]
    np.testing.assert_array_equal(z[n:3 * n - 2], last[n + 2:])


@pytest.mark.parametrize('value,expected', [
    (osqp.SolverStatus.OSQP_SOLVED, SolverStatus.SOLVED),
    (osqp.SolverStatus.OSQP_SOLVED_INACCURATE, SolverStatus.MAX_ITER),
    (osqp.SolverStatus.OSQP_MAX_ITER_REACHED, SolverStatus.MAX_ITER),
    (osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED, SolverStatus.MAX_ITER),
    (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE, SolverStatus.INFEASIBLE),
    (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE, SolverStatus.INFEASIBLE),
    (osqp.SolverStatus.OSQP_DUAL_INFEASIBLE, SolverStatus.ERROR),
    (osqp.SolverStatus.OSQP_NON_CVX, SolverStatus.ERROR),
    (osqp.SolverStatus.OSQP_UNSOLVED, SolverStatus.ERROR),
    (12345, SolverStatus.ERROR)])
def test_osqp_status_map(value, expected):
    assert map_status(int(value)) == expected


def make_pqp(n=10, seed=3, offset_m=0.012, **overrides):
    """Return (solver, qp) loaded with a random feasible instance."""
    cfg = MpcConfig(solver='pqp', **overrides)
    qp = CoarseQp(A, B, n, AXIS, cfg)
    solver = PqpSolver(qp, cfg)
    x0, h = random_instance(seed, n, offset_m)
    solver.update(qp.parameters(x0, h))
    solver.cold_start()
    return solver, qp


def test_pqp_dual_is_row_scaled_to_a_unit_diagonal():
    solver, _ = make_pqp()
    np.testing.assert_allclose(np.diag(solver.q_dual), 1.0, rtol=1e-12)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31))
def test_pqp_majoriser_bounds_the_dual_hessian(seed):
    # K(y) = diag(den / y) with den = Q+ y + max(h+, Q- y) must dominate Q for every y > 0
    solver, _ = make_pqp()
    rng = np.random.default_rng(seed)
    y = np.exp(rng.uniform(-12.0, 3.0, solver.q_dual.shape[0]))
    q_plus = np.maximum(solver.q_dual, 0.0)
    q_minus = np.maximum(-solver.q_dual, 0.0)
    den = q_plus @ y + np.maximum(np.maximum(solver._h, 0.0), q_minus @ y)
    gap = np.linalg.eigvalsh(np.diag(den / y) - solver.q_dual)
    assert gap.min() >= -1e-9 * np.abs(solver.q_dual).max()


@pytest.mark.parametrize('seed', [3, 4, 5])
def test_pqp_dual_objective_never_increases(seed):
    values = []
    for it in range(0, 60, 3):
        solver, _ = make_pqp(seed=seed, pqp_max_iter=max(it, 1), pqp_gap_tol=1e-30)
        solver.solve()
        y = solver._y
        values.append(0.5 * y @ solver.q_dual @ y + solver._h @ y)
    assert np.all(np.diff(values) <= 1e-12 * np.max(np.abs(values)))
    assert values[-1] < values[0]


def test_pqp_result_is_independent_of_the_cost_scale():
    # (28) is invariant to scaling the cost: the same iterates, so the same answer
    solver_a, qp = make_pqp(seed=6)
    res_a = solver_a.solve()
    solver_b, _ = make_pqp(seed=6, q1=2e6, q2=2.0, r=8.0)
    res_b = solver_b.solve()
    assert res_a.status == res_b.status == SolverStatus.SOLVED
    np.testing.assert_allclose(res_a.u_n, res_b.u_n, atol=1e-9)


def test_horizon_mismatch_is_a_value_error():
    x0, h = random_instance(1, 10, 0.0)
    cfg = MpcConfig()
    qp = CoarseQp(A, B, 12, AXIS, cfg)
    with pytest.raises(ValueError):
        qp.parameters(x0, h)
    with pytest.raises(ValueError):
        qp.parameters(x0, dataclasses.replace(h, terminal=np.zeros(3)))


def test_pqp_step_is_update_28_with_the_adaptive_phi():
    solver, _ = make_pqp(seed=4, pqp_max_iter=1, pqp_gap_tol=1e-30)
    y0 = np.full(solver.q_dual.shape[0], MpcConfig().pqp_cold_start
                 * np.max(np.abs(solver._h)))
    solver.solve()
    q_plus = np.maximum(solver.q_dual, 0.0)
    q_minus = np.maximum(-solver.q_dual, 0.0)
    h = solver._h
    phi = np.maximum(q_minus @ y0 - np.maximum(h, 0.0), 0.0) / y0          # diag of phi(y)
    expected = y0 * ((q_minus @ y0 + phi * y0 + np.maximum(-h, 0.0))
                     / (q_plus @ y0 + phi * y0 + np.maximum(h, 0.0)))      # eq. 28
    assert np.any(phi > 0.0)            # the instance exercises the adaptive phi
    np.testing.assert_allclose(solver._y, expected, rtol=1e-12)
