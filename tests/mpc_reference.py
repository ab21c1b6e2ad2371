"""Feasible synthetic references for the coarse MPC tests (no governor needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualstage_common.horizon import AxisHorizon
from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_common.coarse_model import discretize


@dataclass(frozen=True)
class SyntheticReference:
    """A coarse trajectory x_true(m), m = 0..M, and the ref bounds built around it."""

    x_true: np.ndarray       # (M+1, 2)
    ys_bar: np.ndarray       # (M+1,) tracking target: p_true plus a deliberate offset
    u_true: np.ndarray       # (M,)
    ref_max: np.ndarray      # (M+1,), index m = period m (index 0 unused)
    ref_min: np.ndarray      # (M+1,)
    delta_pos_m: float
    delta_vel_mps: float
    stroke_bound_m: float

    def horizon(self, k: int, n: int) -> AxisHorizon:
        """Return the MPC horizon at step k (needs k + N + 1 <= M)."""
        return AxisHorizon(
            ys_bar_m=self.ys_bar[k + 1:k + n + 1].copy(),
            ref_max_m=self.ref_max[k + 1:k + n + 2].copy(),
            ref_min_m=self.ref_min[k + 1:k + n + 2].copy(),
            terminal=self.x_true[k + n].copy(),
            delta_pos_m=self.delta_pos_m, delta_vel_mps=self.delta_vel_mps,
            stroke_bound_m=self.stroke_bound_m)


def make_reference(axis: CoarseAxisConfig, ts_s: float, steps: int, seed: int, *,
                   u_frac: float = 0.3, delta_pos_m: float = 0.003,
                   delta_vel_mps: float = 0.05, stroke_bound_m: float = 0.008,
                   slack_m: float = 0.001, v_lim_mps: float = 0.12,
                   ys_offset_m: float = 0.0) -> SyntheticReference:
    """
    Simulate the coarse plant under an admissible torque sequence and build bounds around it.

    The torque is a saturated speed loop (|u| <= u_frac u_max, |v| ~<= v_lim_mps) towards
    random targets; ref_max(m)
    and ref_min(m) enclose the chord p(m-1), p(m) with a random slack in [0, slack_m]. Raise
    ys_bar = p + ys_offset_m sin(...), so with an offset the target itself is not feasible.
    Raise AssertionError if the result violates the governor's guarantees (checked by
    check_reference), so tests never run on an infeasible reference by accident.
    """
    rng = np.random.default_rng(seed)
    a, b = discretize(axis, ts_s)
    x = np.zeros((steps + 1, 2))
    x[0] = (rng.uniform(-0.05, 0.05), 0.0)
    u = np.zeros(steps)
    target = 0.0
    for m in range(steps):
        if m % 40 == 0:
            target = rng.uniform(-0.15, 0.15)
        v_cmd = np.clip(2.0 * (target - x[m, 0]), -v_lim_mps, v_lim_mps)
        u[m] = np.clip(2.0 * (v_cmd - x[m, 1]), -1.0, 1.0) * u_frac * axis.u_max_nm
        x[m + 1] = a @ x[m] + b * u[m]
    p = x[:, 0]
    ref_max = np.empty(steps + 1)
    ref_min = np.empty(steps + 1)
    ref_max[0] = p[0]
    ref_min[0] = p[0]
    ref_max[1:] = np.maximum(p[:-1], p[1:]) + rng.uniform(0.0, slack_m, steps)
    ref_min[1:] = np.minimum(p[:-1], p[1:]) - rng.uniform(0.0, slack_m, steps)
    # a slowly varying offset: the tracking target leaves the feasible tube, so the output
    # and terminal rows become active
    phase = rng.uniform(0.0, 2.0 * np.pi)
    ys_bar = p + ys_offset_m * np.sin(0.05 * np.arange(steps + 1) + phase)
    ref = SyntheticReference(x, ys_bar, u, ref_max, ref_min, delta_pos_m, delta_vel_mps,
                             stroke_bound_m)
    check_reference(axis, a, b, ref)
    return ref


def check_reference(axis: CoarseAxisConfig, a: np.ndarray, b: np.ndarray,
                    ref: SyntheticReference) -> None:
    """
    Assert the governor's guarantees for every step of ref.

    Boxes inside the limits; Proposition 1 from box(m-1) to box(m) (an admissible u exists for
    every vertex); eq. 19 with the +-delta_pos tightening for ref bounds of period m against
    the centres of boxes m-1 and m.
    """
    dp, dv, d = ref.delta_pos_m, ref.delta_vel_mps, ref.stroke_bound_m
    x = ref.x_true
    assert np.all(np.abs(x[:, 0]) + dp <= axis.stroke_m)
    assert np.all(np.abs(x[:, 1]) + dv <= axis.v_max_mps)
    half = np.array([dp, dv])
    for m in range(1, x.shape[0]):
        for sp_ in (-1.0, 1.0):
            for sv in (-1.0, 1.0):
                v = x[m - 1] + half * (sp_, sv)
                # interval of u with |A v + B u - x(m)| <= half, componentwise
                r = x[m] - a @ v
                lo = np.max((r - half) / b)
                hi = np.min((r + half) / b)
                assert max(lo, -axis.u_max_nm) <= min(hi, axis.u_max_nm), (m, sp_, sv)
        for c in (x[m - 1, 0], x[m, 0]):
            for r in (ref.ref_max[m], ref.ref_min[m]):
                assert abs(r - c) + dp <= d, (m, r, c)


def condensed_by_simulation(a: np.ndarray, b: np.ndarray, n: int, x0: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (free (N, 2), gam_pos (N, N), gam_vel (N, N)) by stepping eq. 4a.

    free[i] is x(k+i+1) with zero input, gam_*[:, j] the response to a unit torque at k+j:
    an independent construction of the prediction (not the matrix powers of qp.py).
    """
    free = np.empty((n, 2))
    x = np.asarray(x0, dtype=float)
    for i in range(n):
        x = a @ x
        free[i] = x
    gam = np.zeros((n, 2, n))
    for j in range(n):
        x = b.copy()
        for i in range(j, n):
            gam[i, :, j] = x
            x = a @ x
    return free, gam[:, 0, :], gam[:, 1, :]


@dataclass(frozen=True)
class ReferenceSolution:
    """A high-accuracy solution of QP (25) in physical units."""

    u_nm: np.ndarray         # (N,)
    cost: float              # J (21)
    duals: np.ndarray        # (3N,) multipliers of the rows u [N m], y [m], v [m/s]


def reference_solution(axis: CoarseAxisConfig, a: np.ndarray, b: np.ndarray, x0: np.ndarray,
                       horizon: AxisHorizon, q1: float, q2: float, r: float
                       ) -> ReferenceSolution:
    """
    Solve QP (25) with cost (21) exactly, independently of the dualstage_mpc forms and solvers.

    Built from condensed_by_simulation in physical units (torque, not normalised); the merged
    interval rows come from qp.merge_bounds, whose exactness test_qp checks against the
    unmerged rows of (25). min |W u - t|^2 s.t. lo <= C u <= hi is a least-squares problem
    with inequality constraints, solved by a finite active-set method: reduced to least
    distance programming and NNLS (Lawson and Hanson, Solving Least Squares Problems, ch. 23;
    scipy's nnls), then the equality-constrained QP on the active rows it finds is solved by
    its KKT system and every KKT condition is asserted (no iteration limit or tolerance of an
    iterative solver decides the answer; a wrong active set fails loudly).
    """
    from scipy.linalg import solve_triangular
    from scipy.optimize import nnls

    from dualstage_mpc.qp import merge_bounds

    n = horizon.horizon_n
    free, gp, gv = condensed_by_simulation(a, b, n, x0)
    w = np.vstack((np.sqrt(q1) * gp, np.sqrt(q2) * gv, np.sqrt(r) * np.eye(n)))
    t = np.concatenate((np.sqrt(q1) * (horizon.ys_bar_m - free[:, 0]),
                        -np.sqrt(q2) * free[:, 1], np.zeros(n)))
    p = merge_bounds(axis, horizon, x0)
    rows = np.vstack((np.eye(n), gp, gv))
    lo = np.concatenate((np.full(n, -axis.u_max_nm), p.pos_lo_m - free[:, 0],
                         p.vel_lo_mps - free[:, 1]))
    hi = np.concatenate((np.full(n, axis.u_max_nm), p.pos_hi_m - free[:, 0],
                         p.vel_hi_mps - free[:, 1]))
    # LSI -> LDP: W = Q R, z = R u - Q't turns the cost into |z|^2 + const and the rows
    # G u >= h (G = [C; -C], h = [lo; -hi]) into E z >= f, E = G R^-1, f = h - E Q't.
    q_w, r_w = np.linalg.qr(w)
    qt = q_w.T @ t
    g = np.vstack((rows, -rows))
    e = solve_triangular(r_w, g.T, trans='T').T
    f = np.concatenate((lo, -hi)) - e @ qt
    # LDP -> NNLS: min |M l - (0, .., 0, 1)| over l >= 0 with M = [E'; f']; the rows with
    # l > 0 are the active rows of the LDP solution z = -res[:n] / res[n].
    m_ldp = np.vstack((e.T, f[None, :]))
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    lam, _ = nnls(m_ldp, rhs, maxiter=50 * m_ldp.shape[1])
    res = m_ldp @ lam - rhs
    assert abs(res[-1]) > 1e-12, 'QP (25) infeasible (the LDP residual vanishes)'
    m_rows = rows.shape[0]
    upper = lam[m_rows:] > 0.0
    lower = (lam[:m_rows] > 0.0) & ~upper          # both only if lo == hi: one equality
    # KKT system of the equality-constrained QP on the active rows (0.5 u'P u + q'u, the
    # cost (21) up to a constant), multipliers y with the sign convention of OSQP (> 0 at an
    # upper bound, < 0 at a lower bound).
    hess = 2.0 * w.T @ w
    grad0 = -2.0 * w.T @ t
    act = np.flatnonzero(upper | lower)
    c_act = rows[act]
    kkt = np.block([[hess, c_act.T], [c_act, np.zeros((act.size, act.size))]])
    bound = np.where(upper[act], hi[act], lo[act])
    sol = np.linalg.solve(kkt, np.concatenate((-grad0, bound)))
    u = sol[:n]
    y = np.zeros(m_rows)
    y[act] = sol[n:]
    # The KKT conditions, to rounding: primal feasibility (relative to each row's scale),
    # dual signs, stationarity. Together they make u the unique optimum (H > 0).
    scale = np.abs(rows).max(axis=1) * np.abs(u).max() + np.maximum(np.abs(lo), np.abs(hi))
    cu = rows @ u
    assert np.all(np.maximum(lo - cu, cu - hi) <= 1e-12 * scale), 'reference not feasible'
    y_tol = 1e-9 * max(1.0, np.abs(y).max())
    assert np.all(y[upper] >= -y_tol) and np.all(y[lower] <= y_tol), 'multiplier sign'
    stat = hess @ u + grad0 + rows.T @ y
    assert np.max(np.abs(stat)) <= 1e-9 * max(1.0, np.abs(grad0).max(),
                                              np.abs(hess).max() * np.abs(u).max()), \
        'reference not stationary'
    cost = float(np.sum((w @ u - t) ** 2))
    return ReferenceSolution(u.copy(), cost, y)
