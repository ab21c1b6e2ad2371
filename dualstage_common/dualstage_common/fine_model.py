"""
Fine-stage model Y_f = w^2 / (s^2 + 2 zeta w s + w^2) U_f (eq. 6): ZOH step and inverse.

Time domain: y'' = w^2 (u - y) - 2 zeta w y', with y the fine position [m] (beam deflection on
the workpiece) and u the commanded position [m]. State x = (position [m], velocity [m/s]).
"""

from __future__ import annotations

import numpy as np

from dualstage_common.plant_config import FineAxisConfig
from dualstage_common.zoh import zoh_discretize


def continuous_model(axis: FineAxisConfig) -> tuple[np.ndarray, np.ndarray]:
    """Return (Ac, Bc) of x' = Ac x + Bc u for eq. 6, x = (position [m], velocity [m/s])."""
    w, z = axis.omega_radps, axis.zeta
    ac = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
    bc = np.array([0.0, w * w])
    return ac, bc


def discretize(axis: FineAxisConfig, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A (2, 2), B (2,)) of x(i+1) = A x(i) + B u(i) with u held over dt_s.

    Exact for a zero-order-hold input: the exponential of the augmented matrix [[Ac, Bc], [0, 0]].
    """
    return zoh_discretize(*continuous_model(axis), dt_s)


def acceleration_mps2(axis: FineAxisConfig, pos_m: float, vel_mps: float,
                      command_m: float) -> float:
    """Return y'' = w^2 (u - y) - 2 zeta w y' (eq. 6 in the time domain) [m/s^2]."""
    w = axis.omega_radps
    return w * w * (command_m - pos_m) - 2.0 * axis.zeta * w * vel_mps


def inverse_command_m(axis: FineAxisConfig, pos_m: float, vel_mps: float,
                      acc_mps2: float) -> float:
    """
    Return the command u [m] under which eq. 6 follows (y, y', y'') exactly.

    u = y + (2 zeta / w) y' + y'' / w^2: the inverse of eq. 6 used as feedforward.
    """
    w = axis.omega_radps
    return pos_m + 2.0 * axis.zeta / w * vel_mps + acc_mps2 / (w * w)


def admissible_command_bound_m(axis: FineAxisConfig) -> float:
    """
    Return the largest |u| [m] the inverse of eq. 6 needs for a target inside the fine limits.

    A target with |y| <= d_max,f, |y'| <= v_max,f, |y''| <= a_max,f needs
    |u| <= d_max,f + 2 zeta v_max,f / w + a_max,f / w^2.
    """
    return inverse_command_m(axis, axis.stroke_m, axis.v_max_mps, axis.a_max_mps2)
