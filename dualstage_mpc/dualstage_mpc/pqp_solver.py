"""
PQP backend: the multiplicative update (28) on the dual (27) of the condensed QP (26).

Written from the math of the paper (eq. 26-28) and of the PQP papers (Brand et al.; Di Cairano,
Brand, Bortoff), not from any reference code.

Primal (26): min 1/2 U'HU + f'U s.t. G U <= b, G = [Ghat; -Ghat] (the interval rows
lo <= Ghat U + c <= hi as two one-sided rows). With Lagrangian U'HU/2 + f'U + y'(GU - b) the
minimiser is U(y) = -H^-1 (f + G'y) and the dual (27) is

    min_y 1/2 y' Q_d y + h'y,  y >= 0,   Q_d = G H^-1 G',  h = b + G H^-1 f.

Row scaling (preconditioning): rows are scaled by D = diag(Q_d)^-1/2 so that the scaled dual
matrix D Q_d D has a unit diagonal (the dual of D G U <= D b; y = D y~).

Update (28): split the scaled Q = Q+ - Q- into its elementwise positive and negative parts and
iterate y_i <- y_i [(Q- + phi) y + h-]_i / [(Q+ + phi) y + h+]_i. It is a majorise-minimise
step: with K(y) = diag([(Q+ + phi) y + h+] / y), the quadratic model around y with curvature
K is, up to a constant, minimised exactly by (28), and it majorises the dual objective whenever
K - Q is positive semidefinite; then every step decreases the dual objective.

Choice of phi. For any symmetric Q and y > 0, diag(|Q| y / y) - Q is PSD (x'Qx <=
sum_ij |Q_ij| |x_i| |x_j| <= sum_i x_i^2 (|Q| y)_i / y_i by the weighted AM-GM inequality,
the lemma behind Lee-Seung multiplicative updates). So K >= diag(|Q| y / y) suffices, i.e.
phi y + h+ >= Q- y componentwise; the smallest such diagonal phi is

    phi(y) = diag(max(Q- y - h+, 0) / y),

recomputed at every iteration from quantities the update needs anyway. With it the
denominator becomes Q+ y + max(h+, Q- y) and the numerator Q- y + max(h+, Q- y) - h, so
phi costs one elementwise max. A constant phi must be large: Q- of the +- row pairs has the
block form [[M-, M+], [M+, M-]] (M = D G_hat H^-1 G_hat' D), with the eigenvalues of -M among
its own, so the smallest constant phi making Q- + phi I PSD is >= lambda_max(M) (about 6
here) and damps every step; phi(y) is zero wherever h+ dominates and converged 1.2-4x faster
on the instances we tried, with the same monotonicity guarantee. The pair structure also
gives Q- y = swap(Q+ y) (Q- = Pi Q+ with Pi swapping the halves), so one (6N, 6N) product per
iteration serves both.

Fixed points: y_i > 0 only where (Q_d y + h)_i = 0 (active row), and y_i -> 0 where the
gradient is positive: the KKT conditions. The dual gradient Q_d y + h = den - num is the slack
b - G U(y) of the scaled rows, so both termination tests cost nothing extra:
primal feasibility min(slack) >= -feas_tol (per row, in the row's limit units) and duality gap
J(U(y)) - dual(y) = y' slack <= gap_tol max(1, J).

Infeasibility (two certificates, tested at the checks). Weak duality: the Lagrangian dual
function is J_unc - (1/2 y'Q_d y + h'y) (J_unc the cost of the unconstrained minimiser) and
never exceeds the cost of a feasible plan, while every feasible plan costs at most
J_max = q1 sum max(ys - lo, hi - ys)^2 + q2 sum max(lo_v^2, hi_v^2) + r N u_max^2 (the worst
point of the merged intervals). A y with J_unc - (1/2 y'Q_d y + h'y) > J_max therefore proves
the QP infeasible; the iterates of an infeasible QP drive the dual objective to -infinity
(about linearly in the iteration count), so they find one. Farkas: the inputs are bounded
(|u~| <= 1 is a row of G), so any feasible U has y'b >= y'GU >= -|G'y|_1; a y with
y'b + |G'y|_1 < 0 is a certificate too. Both need many iterations when the QP is only
slightly infeasible (the dual objective falls slowly), so at the iteration cap a phase-1 LP
(scipy's HiGHS: find any U with G U <= b) decides
between MAX_ITER (feasible, not converged) and INFEASIBLE: about 3 ms at N = 40, paid only
on a step that has failed anyway.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg
import scipy.optimize

from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp, QpParameters
from dualstage_mpc.solver import QpSolver, shift_index, SolveResult, SolverStatus


# lower bound of every dual during the iteration, relative to max |h|: far below anything that
# moves the primal (so it does not change the answer), far above the subnormal range
_ITERATION_FLOOR = 1e-30


class PqpSolver(QpSolver):
    """Parallel QP: the dual multiplicative update (28), all matrices precomputed at setup."""

    name = 'pqp'

    def __init__(self, qp: CoarseQp, cfg: MpcConfig) -> None:
        super().__init__(qp, cfg)
        n = qp.n
        nr = 3 * n                      # interval rows
        m = 2 * nr                      # one-sided rows = dual variables (upper, then lower)
        self._n, self._nr, self._m = n, nr, m
        ghat = qp.ghat
        chol = scipy.linalg.cho_factor(qp.hess)
        hinv_gt = scipy.linalg.cho_solve(chol, ghat.T)          # H^-1 Ghat' (N, 3N)
        mat = ghat @ hinv_gt                                     # Ghat H^-1 Ghat' (3N, 3N)
        mat = 0.5 * (mat + mat.T)
        diag = np.diag(mat).copy()
        if np.any(diag <= 0.0):
            raise ValueError('a constraint row of the QP is zero')
        d = 1.0 / np.sqrt(diag)
        self.row_scale = np.concatenate((d, d))                 # D of the one-sided rows
        mt = d[:, None] * mat * d[None, :]                      # D Ghat H^-1 Ghat' D
        # scaled Q_d = [[M, -M], [-M, M]]; Q+ = [[M+, M-], [M-, M+]]; Q- y = swap(Q+ y)
        m_pos = np.maximum(mt, 0.0)
        m_neg = np.maximum(-mt, 0.0)
        self._q_plus = np.ascontiguousarray(np.block([[m_pos, m_neg], [m_neg, m_pos]]))
        self.q_dual = np.block([[mt, -mt], [-mt, mt]])          # for tests and diagnostics
        # unconstrained minimiser U_unc = -H^-1 f = K_x x0 + K_y ys
        self._k_x = -scipy.linalg.cho_solve(chol, qp.f_x)
        self._k_y = -scipy.linalg.cho_solve(chol, qp.f_ys)
        # rows at U_unc: t = Ghat U_unc + c(x0) = T_x x0 + T_y ys; the dual's h is
        # D (hi - t) for the upper rows and D (t - lo) for the lower rows
        self._t_x = ghat @ self._k_x + qp.c_x
        self._t_y = ghat @ self._k_y
        # primal recovery U(y) = U_unc - H^-1 Ghat' D (y_upper - y_lower)
        self._rec = np.ascontiguousarray(hinv_gt * d[None, :])
        self._ghat_d = np.ascontiguousarray(ghat * d[:, None])  # D Ghat, for Farkas
        self._hess = qp.hess
        self._g = np.vstack((ghat, -ghat))                      # G, for the phase-1 LP
        # warm start: shift each of the 6 blocks (u, y, v rows; upper, lower) by one instant;
        # y = D y~ so the scaled dual of a shifted row is rescaled by D(t+1) / D(t)
        self._shift = shift_index([(j * n, n, 1) for j in range(6)])
        self._shift_gain = self.row_scale[self._shift] / self.row_scale
        # per-step data and work arrays (no allocation inside the iteration)
        self._h = np.empty(m)                   # h of the scaled dual (27)
        self._h_pos = np.empty(m)               # h+
        self._b = np.empty(m)                   # D b, for the Farkas test
        self._z = np.empty(m)                   # Q+ y
        self._t = np.empty(m)                   # max(h+, Q- y)
        self._num = np.empty(m)
        self._den = np.empty(m)
        self._y = np.empty(m)
        self._u_unc = np.zeros(n)
        self._j_unc = 0.0
        self._h_scale = 1.0
        self._last_y: np.ndarray | None = None
        self._warm = False
        self._params: QpParameters | None = None
        self._j_max: float | None = None

    def update(self, params: QpParameters) -> None:
        """Compute h of the scaled dual (27) for params (a few small products)."""
        qp = self.qp
        nr = self._nr
        lo, hi = qp.interval_bounds(params)
        x0, ys = params.x0, params.ys_bar_m
        t = self._t_x @ x0 + self._t_y @ ys
        d = self.row_scale[:nr]
        h = self._h
        np.multiply(d, hi - t, out=h[:nr])
        np.multiply(d, t - lo, out=h[nr:])
        np.maximum(h, 0.0, out=self._h_pos)
        c = qp.c_x @ x0
        np.multiply(d, hi - c, out=self._b[:nr])
        np.multiply(d, c - lo, out=self._b[nr:])
        self._u_unc = self._k_x @ x0 + self._k_y @ ys
        f = qp.linear_term(params)
        # J at U_unc: c - f' H^-1 f / 2 = c + f' U_unc / 2
        self._j_unc = qp.cost_constant(params) + 0.5 * float(f @ self._u_unc)
        self._h_scale = max(float(np.max(np.abs(h))), 1e-300)
        self._params = params
        self._j_max = None              # computed on demand (only a long solve needs it)

    def warm_start(self) -> None:
        """Start from the previous dual shifted by one instant, floored to stay positive."""
        self._warm = self._last_y is not None

    def cold_start(self) -> None:
        """Start from a uniform positive dual."""
        self._last_y = None
        self._warm = False

    def _start_point(self) -> None:
        """Fill y: shifted previous dual (floored) or the uniform cold start."""
        if self._warm and self._last_y is not None:
            np.multiply(self._last_y[self._shift], self._shift_gain, out=self._y)
            np.maximum(self._y, self.cfg.pqp_floor * self._h_scale, out=self._y)
        else:
            self._y.fill(self.cfg.pqp_cold_start * self._h_scale)

    def _primal(self, y: np.ndarray) -> np.ndarray:
        """Return U~(y) = U_unc - H^-1 G' D y."""
        nr = self._nr
        return self._u_unc - self._rec @ (y[:nr] - y[nr:])

    def solve(self) -> SolveResult:
        """Iterate (28) until feasible with a small duality gap, infeasible, or max_iter."""
        t0 = time.perf_counter()
        cfg = self.cfg
        nr = self._nr
        self._start_point()
        y, z, t, num, den = self._y, self._z, self._t, self._num, self._den
        q_plus, h, h_pos = self._q_plus, self._h, self._h_pos
        z2, t2, num2, h_pos2 = (a.reshape(2, nr) for a in (z, t, num, h_pos))
        zq = z2[::-1]                      # Q- y = swap(Q+ y): a view, no copy
        neg_tol = -cfg.feas_tol * self.row_scale
        every = cfg.pqp_check_every
        max_iter = cfg.pqp_max_iter
        floor = _ITERATION_FLOOR * self._h_scale
        status = SolverStatus.MAX_ITER
        it = 0
        next_check = 0
        u_n = None
        objective = float('nan')
        while True:
            # one evaluation of (28) at y: num / den, with phi(y) folded in (docstring)
            np.dot(q_plus, y, out=z)
            np.maximum(zq, h_pos2, out=t2)          # max(h+, Q- y)
            np.add(z, t, out=den)                   # (Q+ + phi) y + h+
            np.add(zq, t2, out=num2)
            num -= h                                # (Q- + phi) y + h-
            if it == next_check or it == max_iter:
                # checks at 0, 1, 2, 4, 8, ... then every `every`: a warm start is often
                # optimal already, a long solve should not pay a check per iteration
                next_check = it + max(1, min(every, it))
                # slack of the scaled rows at U(y) = dual gradient Q y + h = den - num
                slack = den - num
                if not np.all(np.isfinite(slack)):
                    status = SolverStatus.ERROR
                    break
                if np.all(slack >= neg_tol):
                    gap = float(y @ slack)          # J(U(y)) - dual(y)
                    u_try = self._primal(y)
                    du = u_try - self._u_unc
                    j = self._j_unc + 0.5 * float(du @ self._hess @ du)
                    if gap <= cfg.pqp_gap_tol * max(1.0, j):
                        status = SolverStatus.SOLVED
                        u_n = u_try
                        objective = j
                        break
                if it > 0 and self._infeasible(y, slack):
                    status = SolverStatus.INFEASIBLE
                    break
                if it == max_iter:
                    break
            np.divide(num, den, out=num)
            y *= num
            # the floor keeps y > 0 (a zero dual never grows again) and out of the subnormal
            # range, where every floating-point product is ~100x slower
            np.maximum(y, floor, out=y)
            it += 1
        if u_n is None:
            u_n = self._primal(y)
        if status == SolverStatus.MAX_ITER and not self._feasible():
            status = SolverStatus.INFEASIBLE
        if status in (SolverStatus.SOLVED, SolverStatus.MAX_ITER):
            # an unfinished dual is still a good start: a hard QP continues next step
            self._last_y = y.copy()
        return SolveResult(status, u_n, it, time.perf_counter() - t0, objective)

    def _infeasible(self, y: np.ndarray, slack: np.ndarray) -> bool:
        """Return True if y certifies infeasibility (module docstring), slack = Q_d y + h."""
        phi = 0.5 * float(y @ (slack + self._h))          # 1/2 y'Q_d y + h'y
        if self._j_max is None:
            self._j_max = self._worst_feasible_cost()
        if self._j_unc - phi > self._j_max * (1.0 + 1e-9) + 1e-12:
            return True
        nr = self._nr
        w = self._ghat_d.T @ (y[:nr] - y[nr:])
        value = float(y @ self._b) + float(np.abs(w).sum())
        return value < -1e-9 * float(np.abs(y) @ np.abs(self._b))

    def _feasible(self) -> bool:
        """Return False only if a phase-1 LP proves that no U satisfies the rows."""
        nr = self._nr
        d = self.row_scale[:nr]
        b = np.concatenate((self._b[:nr] / d, self._b[nr:] / d))
        res = scipy.optimize.linprog(np.zeros(self._n), A_ub=self._g, b_ub=b,
                                     bounds=(None, None), method='highs')
        return res.status != 2            # 2: infeasible; anything else is not a proof

    def _worst_feasible_cost(self) -> float:
        """Return J_max, an upper bound of J (21) over the merged intervals (docstring)."""
        qp, p = self.qp, self._params
        e = np.maximum(np.abs(p.ys_bar_m - p.pos_lo_m), np.abs(p.pos_hi_m - p.ys_bar_m))
        v = np.maximum(np.abs(p.vel_lo_mps), np.abs(p.vel_hi_mps))
        return float(qp.q1 * (e @ e) + qp.q2 * (v @ v)
                     + qp.r * self._n * self.qp.axis.u_max_nm ** 2)
