"""The one solver contract of the coarse MPC: set up once, update, warm start, solve."""

from __future__ import annotations

import abc
from dataclasses import dataclass
import enum

import numpy as np

from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp, QpParameters


class SolverStatus(enum.IntEnum):
    """Outcome of one QP solve (numbers shared with MpcStatus)."""

    SOLVED = 0        # converged to the solver's tolerances
    MAX_ITER = 1      # iteration limit reached without meeting the tolerances
    INFEASIBLE = 2    # a certificate of primal infeasibility was found
    ERROR = 4         # anything else (non-finite data, solver failure)


@dataclass(frozen=True)
class SolveResult:
    """
    What a solve returns.

    u_n: the last iterate U~ = U / u_max,s, (N,); only a SOLVED one is a plan to apply.
    objective: J (21) of u_n as the solver evaluates it (nan if unknown).
    """

    status: SolverStatus
    u_n: np.ndarray
    iterations: int
    solve_time_s: float
    objective: float = float('nan')


class QpSolver(abc.ABC):
    """
    A solver of one axis' QP (25).

    Lifecycle: the constructor does every parameter-independent step once (factorisations,
    dual matrices); each coarse step calls update() with the new data, then warm_start()
    (start from the previous solution shifted by one step) or cold_start(), then solve().
    """

    name = ''

    def __init__(self, qp: CoarseQp, cfg: MpcConfig) -> None:
        self.qp = qp
        self.cfg = cfg

    @abc.abstractmethod
    def update(self, params: QpParameters) -> None:
        """Load the per-step vectors of params (x0, ys_bar, merged bounds)."""

    @abc.abstractmethod
    def warm_start(self) -> None:
        """Start the next solve from the last solution shifted by one step (if there is one)."""

    @abc.abstractmethod
    def cold_start(self) -> None:
        """Forget the last solution: the next solve starts from the default point."""

    @abc.abstractmethod
    def solve(self) -> SolveResult:
        """Solve the loaded QP; never raise for a numerical outcome (it is a status)."""


def shift_index(blocks: list[tuple[int, int, int]]) -> np.ndarray:
    """
    Return gather indices that shift stacked per-instant blocks by one instant.

    blocks: (start, count, width) runs of `count` instants of `width` entries each; entry j
    of instant t takes the value of instant t+1, the last instant keeps its own.
    """
    parts = []
    for start, count, width in blocks:
        t = np.minimum(np.arange(count) + 1, count - 1)
        parts.append((start + t[:, None] * width + np.arange(width)[None, :]).ravel())
    return np.concatenate(parts)

