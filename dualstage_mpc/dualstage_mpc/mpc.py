"""
Coarse-stage MPC (Problem 2): solve QP (25) each step, apply the first torque or a safe action.

Safe action. A torque is applied from a fresh plan only if the solver reports SOLVED and the plan
passes an independent check of every row of (25) (`CoarseQp.evaluate`), exactly: the solver
gets every interval row tightened by `feas_tol` (`tightened`), so its tolerance is spent inside
the rows, and the plan applied must meet the rows themselves with no violation at all. So the
plan's x(k+N) lies in the terminal box as Proposition 1 assumes, not only within a solver
tolerance of it (issue 16.7).
Otherwise the status says why (MAX_ITER, INFEASIBLE, SAFE_ACTION for a plan that failed the
check, ERROR) and the safe action is applied instead:

1. the previous plan shifted by one step (u(k) := plan(k)), its last entry the braking input
   of its predicted last state, all clipped to +-u_max,s. If the plant followed the last
   prediction, this keeps the state on a trajectory that satisfied every row of the last
   feasible QP, and the governor's guarantees (Proposition 1, eq. 19) make the next QP
   feasible again from there; consecutive failures keep shifting the same plan;
2. braking if there is no plan (first step, or after reset()): the torque that brings the
   velocity to zero in one step, u = -(A x)_v / B_v, clipped to +-u_max,s.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import time
from typing import Sequence

import numpy as np

from dualstage_common.horizon import AxisHorizon, CoarseHorizon
from dualstage_common.plant_config import AxisPair, CoarseAxisConfig, TimingConfig
from dualstage_common.coarse_model import discretize
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp, QpParameters
from dualstage_mpc.solver import SolverStatus
from dualstage_mpc.solver_factory import make_solver


class MpcStatus(enum.IntEnum):
    """Status of one MPC step; the values are those of dualstage_msgs/CoarseCommand STATUS_*."""

    SOLVED = 0          # QP solved and the plan verified; its first torque applied
    MAX_ITER = 1        # iteration limit reached; safe action applied
    INFEASIBLE = 2      # QP infeasible (empty interval row or solver certificate); safe action
    SAFE_ACTION = 3     # solver reported success but the plan failed the row check; safe action
    ERROR = 4           # solver error or non-finite data; safe action applied
    NO_REFERENCE = 5    # the step's coarse reference was lost: safe action (hold_plan)


class SafeAction(enum.IntEnum):
    """Which torque was applied when the fresh plan was not used."""

    NONE = 0            # the fresh plan (status SOLVED)
    SHIFTED_PLAN = 1    # previous plan shifted by one step, clipped
    BRAKE = 2           # braking input (no previous plan)


@dataclass(frozen=True)
class MpcResult:
    """
    One MPC step for one axis.

    u_nm: the torque to apply over [k Ts, (k+1) Ts) [N m]; plan_u (N,) [N m] and plan_x
    (N+1, 2) (position [m], velocity [m/s]) the plan it starts, predicted from x0 (plan_x[0]);
    cost: J (21) of the plan; max_violation: largest row violation of the plan against this
    step's QP, normalised by the row's limit (0 when SOLVED: the rows hold exactly).
    """

    u_nm: float
    status: MpcStatus
    iterations: int
    solve_time_s: float
    plan_u: np.ndarray
    plan_x: np.ndarray
    cost: float
    max_violation: float
    safe_action: SafeAction

    @property
    def solved(self) -> bool:
        """Return True if the torque comes from a fresh, verified plan."""
        return self.status == MpcStatus.SOLVED


_FROM_SOLVER = {
    SolverStatus.MAX_ITER: MpcStatus.MAX_ITER,
    SolverStatus.INFEASIBLE: MpcStatus.INFEASIBLE,
    SolverStatus.ERROR: MpcStatus.ERROR,
}


class CoarseMpc:
    """MPC of one coarse axis: QP (25) built once, solved every Ts by the configured solver."""

    def __init__(self, axis: CoarseAxisConfig, timing: TimingConfig, cfg: MpcConfig) -> None:
        self.axis = axis
        self.timing = timing
        self.cfg = cfg
        self.a, self.b = discretize(axis, timing.ts_s)            # eq. 4a, exact ZOH
        self.n = timing.horizon_n
        self.qp = CoarseQp(self.a, self.b, self.n, axis, cfg)
        self.solver = make_solver(self.qp, cfg)
        self._plan_u: np.ndarray | None = None    # plan the last applied torque belongs to

    def reset(self) -> None:
        """Forget the previous plan and the solver's warm start."""
        self._plan_u = None
        self.solver.cold_start()

    def solve(self, x0: np.ndarray, horizon: AxisHorizon) -> MpcResult:
        """Solve QP (25) from x0 = x_s(k) (position [m], velocity [m/s]) for the horizon."""
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(2)
        if horizon.horizon_n != self.n:
            raise ValueError(f'horizon has N = {horizon.horizon_n}, the MPC N = {self.n}')
        params = self.qp.parameters(x0, horizon)
        if not params.finite():
            # NaN or inf anywhere in x0 or the horizon propagates into params
            return self._fallback(x0, None, MpcStatus.ERROR, 0, t0)
        if params.has_empty_row():
            # an empty interval: infeasible by inspection, no solver call needed
            return self._fallback(x0, params, MpcStatus.INFEASIBLE, 0, t0)
        try:
            self.solver.update(tightened(params, self.cfg.feas_tol))
            if self.cfg.warm_start:
                self.solver.warm_start()
            else:
                self.solver.cold_start()
            res = self.solver.solve()
        except Exception:  # noqa: B902 - a control loop must keep running: report ERROR
            self.solver.cold_start()
            return self._fallback(x0, params, MpcStatus.ERROR, 0, t0)
        iterations = res.iterations
        if res.status != SolverStatus.SOLVED:
            if res.status != SolverStatus.MAX_ITER:
                self.solver.cold_start()      # an unfinished iterate is kept as a warm start
            return self._fallback(x0, params, _FROM_SOLVER[res.status], iterations, t0)
        plan_u = np.clip(res.u_n * self.axis.u_max_nm, -self.axis.u_max_nm, self.axis.u_max_nm)
        plan_x, cost, violation = self.qp.evaluate(params, plan_u)
        if not violation <= 0.0:
            self.solver.cold_start()
            return self._fallback(x0, params, MpcStatus.SAFE_ACTION, iterations, t0)
        self._plan_u = plan_u
        return MpcResult(float(plan_u[0]), MpcStatus.SOLVED, iterations,
                         time.perf_counter() - t0, plan_u, plan_x, cost, violation,
                         SafeAction.NONE)

    def without_reference(self, x0: np.ndarray) -> MpcResult:
        """
        Return the step when its horizon was lost: the safe action, status NO_REFERENCE.

        The previous plan shifted by one step keeps the state on a trajectory that met every
        row of the last QP solved, whose ref bounds the governor had already committed: a
        lost horizon changes nothing the plan relied on. Consecutive losses keep shifting
        (each shift appends a braking input), so a governor gone for good ends in braking.
        """
        return self._fallback(np.asarray(x0, dtype=float).reshape(2), None,
                              MpcStatus.NO_REFERENCE, 0, time.perf_counter())

    # ---- safe action -------------------------------------------------------------------------

    def brake_input(self, x: np.ndarray) -> float:
        """Return the torque that stops the stage in one step, clipped to +-u_max,s [N m]."""
        u = -float(self.a[1] @ x) / float(self.b[1])
        if not np.isfinite(u):
            return 0.0
        return float(np.clip(u, -self.axis.u_max_nm, self.axis.u_max_nm))

    def safe_plan(self, x0: np.ndarray) -> tuple[np.ndarray, SafeAction]:
        """Return the safe torque plan (N,) from x0 and which kind it is (module docstring)."""
        n = self.n
        plan = np.empty(n)
        if self._plan_u is not None:
            plan[:n - 1] = self._plan_u[1:]
            plan[n - 1] = 0.0
            x_last = self.qp.predict(x0, plan)[n - 1]       # state at k+N-1 of the shift
            plan[n - 1] = self.brake_input(x_last)
            kind = SafeAction.SHIFTED_PLAN
        else:
            x = x0.copy()
            for i in range(n):
                plan[i] = self.brake_input(x)
                x = self.a @ x + self.b * plan[i]
            kind = SafeAction.BRAKE
        np.clip(plan, -self.axis.u_max_nm, self.axis.u_max_nm, out=plan)
        return plan, kind

    def _fallback(self, x0: np.ndarray, params: QpParameters | None, status: MpcStatus,
                  iterations: int, t0: float) -> MpcResult:
        """Apply the safe action and return it with status."""
        finite = bool(np.all(np.isfinite(x0)))
        if finite:
            plan_u, kind = self.safe_plan(x0)
        elif self._plan_u is not None:
            plan_u = np.clip(np.append(self._plan_u[1:], 0.0), -self.axis.u_max_nm,
                             self.axis.u_max_nm)
            kind = SafeAction.SHIFTED_PLAN
        else:
            plan_u, kind = np.zeros(self.n), SafeAction.BRAKE
        self._plan_u = plan_u
        if params is not None and finite:
            plan_x, cost, violation = self.qp.evaluate(params, plan_u)
        else:
            plan_x = self.qp.predict(x0, plan_u) if finite else np.full((self.n + 1, 2), np.nan)
            cost, violation = float('nan'), float('nan')
        return MpcResult(float(plan_u[0]), status, iterations, time.perf_counter() - t0,
                         plan_u, plan_x, cost, violation, kind)


def tightened(params: QpParameters, tol: float) -> QpParameters:
    """
    Return params with every interval row shrunk by tol on both sides (normalised units).

    A row narrower than 2 tol is shrunk to its midpoint. A solver result within tol of the
    tightened rows then meets the rows of params exactly.
    """
    mid = 0.5 * (params.lo + params.hi)
    lo = np.minimum(params.lo + tol, mid)
    hi = np.maximum(params.hi - tol, mid)
    return QpParameters(params.theta, lo, hi)


class DualAxisMpc:
    """The X and Y coarse MPCs (independent axes, same equations, own parameters)."""

    def __init__(self, coarse: AxisPair[CoarseAxisConfig], timing: TimingConfig,
                 cfg: MpcConfig) -> None:
        self.axes: AxisPair[CoarseMpc] = AxisPair(CoarseMpc(coarse.x, timing, cfg),
                                                  CoarseMpc(coarse.y, timing, cfg))
        self.cfg = cfg

    def reset(self) -> None:
        """Reset both axes."""
        for mpc in self.axes:
            mpc.reset()

    def solve(self, x0: Sequence[np.ndarray] | np.ndarray,
              horizon: CoarseHorizon) -> AxisPair[MpcResult]:
        """Solve both axes; x0[0], x0[1] are the (position [m], velocity [m/s]) of X and Y."""
        return AxisPair(self.axes.x.solve(x0[0], horizon.x),
                        self.axes.y.solve(x0[1], horizon.y))

    def without_reference(self, x0: Sequence[np.ndarray] | np.ndarray) -> AxisPair[MpcResult]:
        """Both axes' safe action for a step whose horizon was lost (NO_REFERENCE)."""
        return AxisPair(self.axes.x.without_reference(x0[0]),
                        self.axes.y.without_reference(x0[1]))


def applied_torques_nm(results: Sequence[MpcResult],
                       coarse_axes: Sequence[CoarseAxisConfig]) -> tuple[float, float]:
    """
    Return the torques (x, y) [N m] to apply: each result's u_nm clipped to +-u_max,s.

    The servo amplifier saturates at u_max,s: a plan within the solver's tolerance of the
    limit is applied at the limit (the node and the offline loop both call this).
    """
    u = [min(max(float(r.u_nm), -c.u_max_nm), c.u_max_nm) for r, c in zip(results, coarse_axes)]
    return u[0], u[1]
