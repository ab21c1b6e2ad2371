"""Coarse MPC parameters: weights of cost (21), solver choice and limits (group `mpc.*`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dualstage_common.params import param_field, ParamGroup
from dualstage_common.params import validate_fields

SOLVERS = ('osqp', 'pqp')


@dataclass(frozen=True)
class MpcConfig(ParamGroup):
    """
    Weights of cost (21), the QP solver and its stopping rules.

    Weights (Bryson's rule, so that each term of (21) is about 1 at its "acceptable" size):
    q1 = 1 / (1 mm)^2 on the tracking error, r = 1 / u_max^2 with the default u_max = 0.5 N m,
    q2 = 1 / (1 m/s)^2 on the velocity (a light damping term; Q2 = diag(0, q2)). The output
    constraints (25f-25i), not the weights, keep ref within the fine stroke.

    Scaling: the solvers work on variables and rows normalised by the coarse limits (5):
    u / u_max, y / d_max,s, v / v_max, so every quantity is O(1) and one tolerance fits all
    rows. `feas_tol` is in those normalised units: with the default limits 1e-5 means 2.5 um of
    position (0.03 % of a 9 mm tightened fine stroke), 9.5 um/s and 5 uN m. The solver gets
    every row tightened by it and the applied plan must meet the untightened rows exactly.

    Tolerances were chosen on this machine (see bench/mpc.py): OSQP at 1e-6 without polishing
    keeps every row within feas_tol and needs about 30 ADMM iterations per warm-started step;
    polishing (exact active rows) costs one extra factorisation per step.
    """

    PREFIX: ClassVar[str] = 'mpc.'

    q1: float = param_field(1.0e6, 'Q1: weight on (ys_bar - y_s)^2 in (21) [1/m^2]', lb=0.0,
                            lb_open=True, ub=1e12)
    q2: float = param_field(1.0, 'q2 of Q2 = diag(0, q2): weight on v_s^2 in (21) [s^2/m^2]',
                            lb=0.0, ub=1e12)
    r: float = param_field(4.0, 'R: weight on u_s^2 in (21) [1/(N m)^2]', lb=0.0,
                           lb_open=True, ub=1e12)
    solver: str = param_field('osqp', 'QP solver: osqp (sparse ADMM) or pqp (eq. 27-28)',
                              choices=SOLVERS)
    warm_start: bool = param_field(
        True, 'start each solve from the previous solution shifted by one step')
    feas_tol: float = param_field(
        1e-5, 'tightening of every row of the QP handed to the solver, in units of the limit '
        'of the row (u_max, d_max,s, v_max) [-]: the solver\'s tolerance is spent inside the '
        'rows, and the plan applied must meet the rows themselves exactly', lb=0.0,
        lb_open=True, ub=1e-2)
    osqp_max_iter: int = param_field(4000, 'OSQP: ADMM iteration limit', lb=1, ub=1000000)
    osqp_eps_abs: float = param_field(
        1e-6, 'OSQP: absolute primal/dual residual tolerance (normalised units) [-]', lb=0.0,
        lb_open=True, ub=1e-2)
    osqp_eps_rel: float = param_field(
        1e-6, 'OSQP: relative residual tolerance [-]', lb=0.0, ub=1e-2)
    osqp_polishing: bool = param_field(
        False, 'OSQP: polish the solution on the guessed active set (exact active rows)')
    pqp_max_iter: int = param_field(
        2000, 'PQP: iteration limit of update (28); 2000 is about one Ts at N = 40 here',
        lb=1, ub=1000000)
    pqp_gap_tol: float = param_field(
        1e-6, 'PQP: duality-gap tolerance, relative to max(1, J) [-]', lb=0.0, lb_open=True,
        ub=1e-1)
    pqp_cold_start: float = param_field(
        1e-3, 'PQP: cold-start dual, relative to max |h| of the scaled dual [-]', lb=0.0,
        lb_open=True, ub=1e3)
    pqp_floor: float = param_field(
        1e-12, 'PQP: floor of the warm-started dual (a zero dual never grows again), relative '
        'to max |h| [-]', lb=0.0, lb_open=True, ub=1.0)
    pqp_check_every: int = param_field(
        10, 'PQP: largest number of iterations between two termination checks (checks at '
        'iterations 0, 1, 2, 4, 8, ... up to that spacing)', lb=1, ub=1000)
    ref_timeout_s: float = param_field(
        0.5, 'node: wall time to wait for a step\'s horizon after its state before the step '
        'is taken as lost (safe action, NO_REFERENCE) [s]', lb=0.0, lb_open=True, ub=3600.0)

    def __post_init__(self) -> None:
        validate_fields(self)
