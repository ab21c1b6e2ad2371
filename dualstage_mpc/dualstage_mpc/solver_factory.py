"""The MPC's solver factory: the backend named by mpc.solver (kept apart from the contract)."""

from __future__ import annotations

from dualstage_mpc.config import MpcConfig
from dualstage_mpc.osqp_solver import OsqpSolver
from dualstage_mpc.pqp_solver import PqpSolver
from dualstage_mpc.qp import CoarseQp
from dualstage_mpc.solver import QpSolver

SOLVERS: dict[str, type[QpSolver]] = {'osqp': OsqpSolver, 'pqp': PqpSolver}


def make_solver(qp: CoarseQp, cfg: MpcConfig) -> QpSolver:
    """Return the solver named by cfg.solver ('osqp' or 'pqp')."""
    try:
        return SOLVERS[cfg.solver](qp, cfg)
    except KeyError:
        raise ValueError(f'unknown solver {cfg.solver!r}; choose one of {sorted(SOLVERS)}') \
            from None
