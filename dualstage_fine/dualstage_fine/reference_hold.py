"""
The fine node's reference when the governor is gone: stop the last reference, then hold it.

If the governor stops publishing, the fine node has no ref(i) for the coming period. It then
brings the reference to rest from its last sample (position [m], velocity [m/s]) at the
reference's own acceleration limit a_max,f - a_bound,s per axis (PlantConfig.ref_a_max_mps2,
so that the fine target ref - y_s stays within a_max,f whatever the coarse stage does,
braking included) and holds it there: the beam stays where the reference stopped while the
sim brakes the coarse stage (dualstage_sim.safe_stop).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


class ReferenceHold:
    """Per axis: decelerate from the last reference sample at a_max [m/s^2], then hold."""

    def __init__(self, pos_m: Sequence[float], vel_mps: Sequence[float],
                 a_max_mps2: Sequence[float], tf_s: float) -> None:
        self.pos_m = np.array(pos_m, dtype=float)
        self.vel_mps = np.array(vel_mps, dtype=float)
        self.a_max_mps2 = np.array(a_max_mps2, dtype=float)
        if not np.all(self.a_max_mps2 > 0.0):
            raise ValueError(f'a_max_mps2 must be > 0, got {a_max_mps2}')
        self.tf_s = float(tf_s)

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the next n samples (position [m], velocity [m/s], acceleration [m/s^2]), (n, 2).

        Velocity falls by at most a_max Tf per tick to exactly 0; position integrates the
        velocity by the trapezoid rule, so the samples are those of a motion with piecewise
        constant acceleration |a| <= a_max.
        """
        pos = np.empty((n, 2))
        vel = np.empty((n, 2))
        acc = np.empty((n, 2))
        dv_max = self.a_max_mps2 * self.tf_s
        for i in range(n):
            v0 = self.vel_mps
            v1 = v0 - np.clip(v0, -dv_max, dv_max)
            acc[i] = (v1 - v0) / self.tf_s
            self.pos_m = self.pos_m + 0.5 * (v0 + v1) * self.tf_s
            self.vel_mps = v1
            pos[i], vel[i] = self.pos_m, v1
        return pos, vel, acc

    @property
    def at_rest(self) -> bool:
        """Return True once the held reference no longer moves."""
        return bool(np.all(self.vel_mps == 0.0))
