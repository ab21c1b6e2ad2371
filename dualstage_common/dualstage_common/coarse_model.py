"""Exact zero-order-hold discretisation of the coarse stage, J_s y'' + b_s y' = L u_s (eq. 3-4)."""

from __future__ import annotations

import numpy as np

from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_common.zoh import zoh_discretize

C_OUTPUT = np.array([1.0, 0.0])   # y_s = C x_s (eq. 4b), x_s = (position [m], velocity [m/s])


def continuous_model(axis: CoarseAxisConfig) -> tuple[np.ndarray, np.ndarray]:
    """Return (Ac, Bc) of x' = Ac x + Bc u for eq. 3, x = (position [m], velocity [m/s])."""
    ac = np.array([[0.0, 1.0], [0.0, -axis.damping_nspm / axis.inertia_kg]])
    bc = np.array([0.0, axis.gain_n_per_nm / axis.inertia_kg])
    return ac, bc


def discretize(axis: CoarseAxisConfig, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A (2, 2), B (2,)) of x(k+1) = A x(k) + B u(k) with u held over dt_s (eq. 4a).

    Exact for a zero-order-hold input: the exponential of the augmented matrix [[Ac, Bc], [0, 0]].
    """
    return zoh_discretize(*continuous_model(axis), dt_s)


def coarse_acceleration_mps2(axis: CoarseAxisConfig, vel_mps: float, torque_nm: float) -> float:
    """Return y_s'' = (L u_s - b_s y_s') / J_s (eq. 3) under the held torque [m/s^2]."""
    return (axis.gain_n_per_nm * torque_nm - axis.damping_nspm * vel_mps) / axis.inertia_kg
