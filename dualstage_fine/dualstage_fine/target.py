"""The fine stage's target y_f_bar = ref - y_s (eq. 1) with its velocity and acceleration."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class FineTarget:
    """Target of one fine axis at one tick: position [m], velocity [m/s], acceleration [m/s^2]."""

    pos_m: float
    vel_mps: float
    acc_mps2: float


def fine_target(ref_pos_m: float, ref_vel_mps: float, ref_acc_mps2: float,
                coarse_pos_m: float, coarse_vel_mps: float,
                coarse_acc_mps2: float) -> FineTarget:
    """
    Return y_f_bar = ref - y_s (eq. 1) and its first two derivatives.

    The coarse acceleration is the model's (eq. 3) under the torque held over the current
    coarse period, from the measured coarse velocity (see coarse_acceleration_mps2): it is
    exact for the plant of eq. 3 and removes the lag a zero coarse acceleration would leave
    while the coarse stage accelerates (up to a_bound,s / w_f^2 of command error).
    """
    return FineTarget(ref_pos_m - coarse_pos_m, ref_vel_mps - coarse_vel_mps,
                      ref_acc_mps2 - coarse_acc_mps2)


def tick_mean_acceleration(ref_vel_mps: np.ndarray, ref_acc_mps2: np.ndarray,
                           tf_s: float) -> np.ndarray:
    """
    Return the mean ref acceleration over each tick [i Tf, (i+1) Tf] of a period, (Nf, 2).

    What a zero-order-hold feedforward needs is the acceleration over the coming tick, not at
    its first instant: a bang-bang phase of ref switches anywhere inside a tick, and the
    sample at the tick's start then carries the old phase for the whole tick (up to
    2 a_ref of error, about 0.45 mm of command with the default fine stage). Inside a period
    the mean is exact from the velocity samples, (v(i+1) - v(i)) / Tf; the last tick of the
    period has no next sample in the period and keeps its sampled acceleration.
    """
    vel = np.asarray(ref_vel_mps, dtype=float)
    out = np.array(ref_acc_mps2, dtype=float, copy=True)
    out[:-1] = (vel[1:] - vel[:-1]) / tf_s
    return out
