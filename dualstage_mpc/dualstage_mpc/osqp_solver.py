"""OSQP (ADMM) backend on the sparse form of QP (25): factorised once, vectors updated."""

from __future__ import annotations

import time

import numpy as np
import osqp

from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp, QpParameters
from dualstage_mpc.solver import QpSolver, shift_index, SolveResult, SolverStatus

_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: SolverStatus.SOLVED,
    # inaccurate: the tolerances were not met within max_iter (checked at 10x tolerances)
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: SolverStatus.MAX_ITER,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: SolverStatus.MAX_ITER,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: SolverStatus.MAX_ITER,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: SolverStatus.INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolverStatus.INFEASIBLE,
}


ADMM_RELAXATION = 1.2   # OSQP alpha in (0, 2); see OsqpSolver


def map_status(status_val: int) -> SolverStatus:
    """Map OSQP's status value to SolverStatus (dual infeasible, non-convex, ...: ERROR)."""
    try:
        return _STATUS.get(osqp.SolverStatus(status_val), SolverStatus.ERROR)
    except ValueError:
        return SolverStatus.ERROR


class OsqpSolver(QpSolver):
    """
    OSQP on z = (U~, x~(k+1..k+N)) with the dynamics as equality rows.

    P and A never change, so the KKT matrix is factorised once in setup; each step only
    q, l, u are updated. The one exception is OSQP's adaptive rho (iteration-based, every 25
    iterations, deterministic): a rho change refactorises; without it the active-constraint
    steps took 5-12x more iterations. Warm start passes the previous primal and dual solution
    shifted by one instant, its new last state extrapolated by the dynamics (25b) from the
    last one with the last torque kept, so that the start meets the equality rows; a cold
    start passes zeros. The ADMM relaxation is 1.2 (OSQP's default 1.6 overshoots from a start
    that is already close): with both, ADMM iterations per axis and step at N = 40 (same
    tolerances; bench/mpc.py's workloads) went from 22.0 to 7.7 on grid's governor, 30.1 to
    9.4 on random's, 30.9 to 19.3 on the stress reference.
    """

    name = 'osqp'

    def __init__(self, qp: CoarseQp, cfg: MpcConfig) -> None:
        super().__init__(qp, cfg)
        n = qp.n
        self._n = n
        p_mat, a_mat = qp.sparse_matrices()
        self._q = np.zeros(3 * n)
        self._lo = np.zeros(5 * n)
        self._hi = np.zeros(5 * n)
        self._lo[2 * n:3 * n] = -1.0
        self._hi[2 * n:3 * n] = 1.0
        self._lo[3 * n:] = -1.0
        self._hi[3 * n:] = 1.0
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=p_mat, q=self._q, A=a_mat, l=self._lo, u=self._hi, verbose=False,
            eps_abs=cfg.osqp_eps_abs, eps_rel=cfg.osqp_eps_rel, max_iter=cfg.osqp_max_iter,
            polishing=cfg.osqp_polishing, warm_starting=True,
            # iteration-based rho adaptation: deterministic (the time-based one is not)
            adaptive_rho=True, adaptive_rho_interval=25, check_termination=5,
            alpha=ADMM_RELAXATION)
        # z: U~ (N instants x 1), then x~ (N x 2); y: dynamics (N x 2), U~ box, x~ box
        self._shift_z = shift_index([(0, n, 1), (n, n, 2)])
        self._shift_y = shift_index([(0, n, 2), (2 * n, n, 1), (3 * n, n, 2)])
        self._last_x: np.ndarray | None = None
        self._last_y: np.ndarray | None = None
        self._const = 0.0
        self._ext = _extension_solver(self._solver)

    def update(self, params: QpParameters) -> None:
        """Load q, l, u of the sparse form (P and A stay factorised)."""
        self.qp.sparse_vectors(params, self._q, self._lo, self._hi)
        self._const = self.qp.sparse_cost_constant(params)
        if self._ext is not None:
            # every entry is finite (QpParameters checked), so OSQP's clamp to +-OSQP_INFTY
            # in osqp.OSQP.update changes nothing; the vectors go to the solver as they are
            self._ext.update_data_vec(q=self._q, l=self._lo, u=self._hi)
        else:
            self._solver.update(q=self._q, l=self._lo, u=self._hi)

    def warm_start(self) -> None:
        """Start from the previous primal/dual solution shifted by one instant."""
        if self._last_x is None:
            self.cold_start()
            return
        self._solver.warm_start(x=self.shifted_primal(), y=self._last_y[self._shift_y])

    def shifted_primal(self) -> np.ndarray:
        """
        Return the warm start z: the last solution shifted by one instant, its end extrapolated.

        The torques and states move one instant earlier; the last torque is kept and the new
        last state x~(k+N+1) = A~ x~(k+N) + B~ u~(k+N-1) (eq. 25b), so the start meets every
        dynamics row but the first (whose bound is the new measured state).
        """
        if self._last_x is None:
            raise ValueError('no previous solution to shift')
        n = self._n
        z = self._last_x[self._shift_z]
        last = slice(3 * n - 2, 3 * n)
        z[last] = self.qp.a_n @ self._last_x[last] + self.qp.b_n * z[n - 1]
        return z

    def cold_start(self) -> None:
        """Start from zero primal and dual."""
        self._last_x = None
        self._last_y = None
        self._solver.warm_start(x=np.zeros(3 * self._n), y=np.zeros(5 * self._n))

    def solve(self) -> SolveResult:
        """Run OSQP; return its status mapped, U~ and its own timing (setup excluded)."""
        t0 = time.perf_counter()
        if self._ext is not None:
            # the extension's own solve: osqp.OSQP.solve copies every info field into a new
            # namespace per call (about as long as a warm-started solve's ADMM here)
            self._ext.solve()
            info, x, y = self._ext.info, self._ext.solution.x, self._ext.solution.y
        else:
            res = self._solver.solve(raise_error=False)
            info, x, y = res.info, res.x, res.y
        elapsed = time.perf_counter() - t0
        status = map_status(info.status_val)
        if x is None or not np.all(np.isfinite(x)):
            status = SolverStatus.INFEASIBLE if status == SolverStatus.INFEASIBLE \
                else SolverStatus.ERROR
            u_n = np.full(self._n, np.nan)
        else:
            u_n = x[:self._n].copy()
        if status in (SolverStatus.SOLVED, SolverStatus.MAX_ITER):
            # an unfinished iterate is still a good start: a hard QP continues next step
            self._last_x = x.copy()
            self._last_y = np.array(y, dtype=float)
        objective = float(info.obj_val) + self._const
        return SolveResult(status, u_n, int(info.iter), elapsed, objective)


def _extension_solver(solver: osqp.OSQP):
    """
    Return the compiled solver behind osqp.OSQP (osqp-python 1.x: its `_solver`), or None.

    Used for update and solve only, with the same calls the wrapper makes; None (another
    osqp-python layout) keeps the public wrapper.
    """
    ext = getattr(solver, '_solver', None)
    needed = ('update_data_vec', 'solve', 'info', 'solution', 'warm_start')
    return ext if ext is not None and all(hasattr(ext, a) for a in needed) else None
