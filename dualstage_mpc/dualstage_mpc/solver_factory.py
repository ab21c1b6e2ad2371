"""The MPC's solver factory: the backend named by mpc.solver (kept apart from the contract)."""

from __future__ import annotations

import importlib

from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp
from dualstage_mpc.solver import QpSolver

# name -> (module, class). A backend's module is imported when a solver of it is made, so a
# process running the default OSQP never imports PQP's scipy.optimize (0.2-0.5 s of every
# mpc process start; issue 17.4).
SOLVERS: dict[str, tuple[str, str]] = {'osqp': ('dualstage_mpc.osqp_solver', 'OsqpSolver'),
                                       'pqp': ('dualstage_mpc.pqp_solver', 'PqpSolver')}


def solver_class(name: str) -> type[QpSolver]:
    """Return the solver class of backend `name` ('osqp' or 'pqp'); ValueError if unknown."""
    try:
        module, cls = SOLVERS[name]
    except KeyError:
        raise ValueError(f'unknown solver {name!r}; choose one of {sorted(SOLVERS)}') \
            from None
    return getattr(importlib.import_module(module), cls)


def make_solver(qp: CoarseQp, cfg: MpcConfig) -> QpSolver:
    """Return the solver named by cfg.solver ('osqp' or 'pqp')."""
    return solver_class(cfg.solver)(qp, cfg)
