"""
Plant simulation: the coarse stage (eq. 3) and the fine stage (eq. 6) per axis, exact ZOH.

Each plant advances one fine tick Tf with its input held (zero-order hold), in `substeps` equal
exact steps. The exact discretisation makes the end state independent of the substep count;
substeps only sample the motion inside the tick, so that the per-tick peaks of speed and
acceleration that the metrics check include the inter-tick motion.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dualstage_common.plant_config import CoarseAxisConfig, FineAxisConfig, PlantConfig
from dualstage_common import fine_model
from dualstage_common.coarse_model import coarse_acceleration_mps2
from dualstage_common import coarse_model


def _substep_s(dt_s: float, substeps: int) -> float:
    """Return dt_s / substeps after checking both."""
    if not dt_s > 0.0:
        raise ValueError(f'dt_s must be > 0, got {dt_s}')
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f'substeps must be an integer >= 1, got {substeps}')
    return dt_s / int(substeps)


class _ZohPlant:
    """A 2-state plant x = (position [m], velocity [m/s]) with an exact ZOH step."""

    def __init__(self, a: np.ndarray, b: np.ndarray, dt_s: float, substeps: int) -> None:
        self.dt_s = float(dt_s)
        self.substeps = int(substeps)
        self._a = a
        self._b = b
        self.pos_m = 0.0
        self.vel_mps = 0.0
        self.input = 0.0
        self.peak_speed_mps = 0.0
        self.peak_abs_acc_mps2 = 0.0

    def _acc(self, pos_m: float, vel_mps: float, u: float) -> float:
        raise NotImplementedError

    @property
    def acc_mps2(self) -> float:
        """Acceleration now [m/s^2] under the input last applied (held)."""
        return self._acc(self.pos_m, self.vel_mps, self.input)

    def reset(self, pos_m: float = 0.0, vel_mps: float = 0.0) -> None:
        """Set the state, zero the held input and the peaks."""
        self.pos_m, self.vel_mps = float(pos_m), float(vel_mps)
        self.input = 0.0
        self.peak_speed_mps = abs(self.vel_mps)
        self.peak_abs_acc_mps2 = 0.0

    def advance(self, u: float) -> None:
        """
        Hold u over one period dt_s and step the state exactly.

        peak_speed_mps and peak_abs_acc_mps2 then hold the largest |velocity| and
        |acceleration| seen at the substep instants of this period (both ends included).
        """
        u = float(u)
        self.input = u
        a, b = self._a, self._b
        p, v = self.pos_m, self.vel_mps
        peak_v = abs(v)
        peak_a = abs(self._acc(p, v, u))
        for _ in range(self.substeps):
            p, v = (a[0, 0] * p + a[0, 1] * v + b[0] * u,
                    a[1, 0] * p + a[1, 1] * v + b[1] * u)
            peak_v = max(peak_v, abs(v))
            peak_a = max(peak_a, abs(self._acc(p, v, u)))
        self.pos_m, self.vel_mps = p, v
        self.peak_speed_mps, self.peak_abs_acc_mps2 = peak_v, peak_a


class CoarsePlant(_ZohPlant):
    """One coarse axis, J_s y'' + b_s y' = L u_s (eq. 3); the input is the torque [N m]."""

    def __init__(self, axis: CoarseAxisConfig, dt_s: float, substeps: int = 1) -> None:
        self.axis = axis
        a, b = coarse_model.discretize(axis, _substep_s(dt_s, substeps))
        super().__init__(a, b, dt_s, substeps)

    def _acc(self, pos_m: float, vel_mps: float, u: float) -> float:
        return coarse_acceleration_mps2(self.axis, vel_mps, u)


class FinePlant(_ZohPlant):
    """One fine axis, Y_f = w^2/(s^2 + 2 zeta w s + w^2) U_f (eq. 6); input: command [m]."""

    def __init__(self, axis: FineAxisConfig, dt_s: float, substeps: int = 1) -> None:
        self.axis = axis
        a, b = fine_model.discretize(axis, _substep_s(dt_s, substeps))
        super().__init__(a, b, dt_s, substeps)

    def _acc(self, pos_m: float, vel_mps: float, u: float) -> float:
        return fine_model.acceleration_mps2(self.axis, pos_m, vel_mps, u)


class DualStagePlant:
    """Both stages, both axes, advanced together by one fine tick Tf."""

    def __init__(self, plant: PlantConfig, substeps: int = 1) -> None:
        tf = plant.timing.tf_s
        self.coarse = tuple(CoarsePlant(c, tf, substeps) for c in plant.coarse)
        self.fine = tuple(FinePlant(f, tf, substeps) for f in plant.fine)
        self.time_s = 0.0
        self.tick = 0
        self.tf_s = tf

    def reset(self, coarse_pos_m: Sequence[float], coarse_vel_mps: Sequence[float] = (0, 0),
              fine_pos_m: Sequence[float] = (0, 0),
              fine_vel_mps: Sequence[float] = (0, 0)) -> None:
        """Set the state of both stages (x, y) and the clock to zero."""
        for i in range(2):
            self.coarse[i].reset(coarse_pos_m[i], coarse_vel_mps[i])
            self.fine[i].reset(fine_pos_m[i], fine_vel_mps[i])
        self.time_s = 0.0
        self.tick = 0

    def advance(self, torque_nm: Sequence[float], fine_cmd_m: Sequence[float]) -> None:
        """Hold the coarse torques and fine commands (x, y) over one tick Tf."""
        for i in range(2):
            self.coarse[i].advance(torque_nm[i])
            self.fine[i].advance(fine_cmd_m[i])
        self.tick += 1
        self.time_s = self.tick * self.tf_s

    @property
    def coarse_pos_m(self) -> np.ndarray:
        """Coarse position y_s (x, y) [m]."""
        return np.array([p.pos_m for p in self.coarse])

    @property
    def coarse_vel_mps(self) -> np.ndarray:
        """Coarse velocity y_s' (x, y) [m/s]."""
        return np.array([p.vel_mps for p in self.coarse])

    @property
    def fine_pos_m(self) -> np.ndarray:
        """Fine position y_f (x, y) [m]."""
        return np.array([p.pos_m for p in self.fine])

    @property
    def fine_vel_mps(self) -> np.ndarray:
        """Fine velocity y_f' (x, y) [m/s]."""
        return np.array([p.vel_mps for p in self.fine])

    @property
    def beam_pos_m(self) -> np.ndarray:
        """Beam position on the workpiece y_s + y_f (x, y) [m]."""
        return self.coarse_pos_m + self.fine_pos_m
