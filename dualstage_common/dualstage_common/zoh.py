"""Exact zero-order-hold discretisation of a continuous-time linear model x' = Ac x + Bc u."""

from __future__ import annotations

import numpy as np


def zoh_discretize(ac: np.ndarray, bc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A, B) of x(k+1) = A x(k) + B u(k) with u held over dt_s (single input).

    Exact for a zero-order-hold input: the exponential of the augmented matrix [[Ac, Bc], [0, 0]].
    """
    if not dt_s > 0.0:
        raise ValueError(f'dt_s must be > 0, got {dt_s}')
    # imported here, not with the module: scipy.linalg is ~40 % of a node's import time, which a
    # node that only answers --help or refuses its parameters never needs (issue 17.4)
    from scipy.linalg import expm
    n = ac.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = ac
    m[:n, n] = bc
    e = expm(m * dt_s)
    return e[:n, :n].copy(), e[:n, n].copy()
