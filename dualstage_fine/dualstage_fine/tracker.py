"""The fine stage's per-tick loop: target ref - y_s (eq. 1), feedforward and PID, both axes."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dualstage_common.plant_config import PlantConfig
from dualstage_fine.config import FinePidConfig
from dualstage_fine.pid import DualFineController
from dualstage_common.coarse_model import coarse_acceleration_mps2
from dualstage_fine.target import tick_mean_acceleration


class FineTracker:
    """
    What runs every Tf on the fine stage, shared by the fine node and the offline loop.

    begin_period() takes the Nf ref samples of coarse period k and the coarse torque held over
    it; tick() takes the measured state of one tick and returns the fine command. Only data
    that the topics carry goes in (docs/internals.md: bit-exact reproduction).
    """

    def __init__(self, plant: PlantConfig, cfg: FinePidConfig) -> None:
        self.coarse_axes = tuple(plant.coarse)
        self.tf_s = plant.timing.tf_s
        self.controller = DualFineController(plant, cfg)
        self.acc_ff_mps2 = np.zeros((plant.timing.nf, 2))
        self.torque_nm = (0.0, 0.0)

    def reset(self) -> None:
        """Reset the PID states."""
        self.controller.reset()

    def begin_period(self, ref_vel_mps: np.ndarray, ref_acc_mps2: np.ndarray,
                     torque_nm: Sequence[float]) -> None:
        """Take the period's ref velocity/acceleration (Nf, 2) and the held torque (x, y)."""
        self.acc_ff_mps2 = tick_mean_acceleration(ref_vel_mps, ref_acc_mps2, self.tf_s)
        self.torque_nm = (float(torque_nm[0]), float(torque_nm[1]))

    def tick(self, j: int, ref_pos_m: Sequence[float], ref_vel_mps: Sequence[float],
             coarse_pos_m: Sequence[float], coarse_vel_mps: Sequence[float],
             fine_pos_m: Sequence[float]) -> tuple[np.ndarray, tuple[float, float]]:
        """
        Return (fine command (x, y) [m], coarse acceleration (x, y) [m/s^2]) for tick j.

        Target y_f_bar = ref - y_s (eq. 1), velocity ref' - y_s', acceleration the tick-mean
        ref acceleration minus the coarse acceleration of eq. 3 under the held torque.
        """
        acc_c = (coarse_acceleration_mps2(self.coarse_axes[0], coarse_vel_mps[0],
                                          self.torque_nm[0]),
                 coarse_acceleration_mps2(self.coarse_axes[1], coarse_vel_mps[1],
                                          self.torque_nm[1]))
        a_ff = self.acc_ff_mps2[j]
        cmd = self.controller.step(
            (ref_pos_m[0] - coarse_pos_m[0], ref_pos_m[1] - coarse_pos_m[1]),
            (ref_vel_mps[0] - coarse_vel_mps[0], ref_vel_mps[1] - coarse_vel_mps[1]),
            (a_ff[0] - acc_c[0], a_ff[1] - acc_c[1]), fine_pos_m)
        return cmd, acc_c
