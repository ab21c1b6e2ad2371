"""The fine stage's per-tick loop: target ref - y_s (eq. 1), feedforward and PID, both axes."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from dualstage_common.plant_config import PlantConfig
from dualstage_fine.config import FinePidConfig
from dualstage_fine.pid import DualFineController
from dualstage_common import coarse_model
from dualstage_common.coarse_model import coarse_acceleration_mps2
from dualstage_fine.target import tick_mean_acceleration

REST_SPEED_MPS = 1e-9      # [m/s] a ref velocity sample this small is ref at rest
ARRIVAL_WINDOW = 8         # [ticks] how far ahead an arrival is planned (arrival_plan)


class FineTracker:
    """
    What runs every Tf on the fine stage, shared by the fine node and the offline loop.

    begin_period() takes the Nf ref samples of coarse period k, the first sample of period
    k+1 (committed by the governor one period ahead) and the coarse torque held over it;
    tick() takes the measured state of one tick and returns the fine command. Only data that
    the topics carry goes in (docs/internals.md: bit-exact reproduction).

    Exact at the tick (when the period's positions and the measured fine velocity are given):
    the target of tick i+1 is ref(i+1) - y_s(i+1), with y_s(i+1) the exact ZOH step of eq. 3
    from the measured coarse state under the held torque, and the fine command is the one-step
    inverse of the ZOH fine plant onto it (FineController.step_exact), kept inside the plant's
    acceleration limit. ref(i+1) of the period's last tick is the next period's first sample;
    without it (a realtime node that has not got it yet) the tick extrapolates ref by its
    sampled velocity and acceleration.

    Arrivals: a tick at which ref rests (both velocity samples within REST_SPEED_MPS of 0:
    every arrival, ref decelerating onto its target at a fine tick) up to ARRIVAL_WINDOW ticks
    ahead inside the period (its end included, when the next sample is known) gets a plan
    (arrival_plan): the targets of the ticks up to it, y_s stepped exactly under the held
    torque, go to step_exact, which keeps the arrival's last command clip-free when it can.
    """

    def __init__(self, plant: PlantConfig, cfg: FinePidConfig) -> None:
        self.coarse_axes = tuple(plant.coarse)
        self.tf_s = plant.timing.tf_s
        self.controller = DualFineController(plant, cfg)
        self.acc_ff_mps2 = np.zeros((plant.timing.nf, 2))
        self.torque_nm = (0.0, 0.0)
        # first row of the coarse ZOH step over Tf, per axis, as plain floats (per tick)
        steps = [coarse_model.discretize(c, self.tf_s) for c in plant.coarse]
        self._coarse_row = tuple((float(a[0, 0]), float(a[0, 1]), float(b[0]))
                                 for a, b in steps)
        self._coarse_vel_row = tuple((float(a[1, 0]), float(a[1, 1]), float(b[1]))
                                     for a, b in steps)
        self.ref_pos_m: Optional[list] = None    # Nf + 1 rows (x, y): the period + the next
        self.rest_ticks: list = []               # ticks 1..Nf of the period where ref rests

    def reset(self) -> None:
        """Reset the PID states."""
        self.controller.reset()

    def begin_period(self, ref_vel_mps: np.ndarray, ref_acc_mps2: np.ndarray,
                     torque_nm: Sequence[float], ref_pos_m: Optional[np.ndarray] = None,
                     next_ref_pos_m: Optional[Sequence[float]] = None,
                     next_ref_vel_mps: Optional[Sequence[float]] = None) -> None:
        """
        Take the period's ref samples (Nf, 2), the held torque (x, y) and ref(i+1) of its end.

        ref_pos_m (the period's positions) selects the exact one-step inverse; next_ref_pos_m
        is the first sample of the next period (None: extrapolated at the last tick), and
        next_ref_vel_mps its velocity (None: an arrival there is not planned).
        """
        vel = np.asarray(ref_vel_mps, dtype=float)
        acc = np.asarray(ref_acc_mps2, dtype=float)
        self.acc_ff_mps2 = tick_mean_acceleration(vel, acc, self.tf_s)
        self.torque_nm = (float(torque_nm[0]), float(torque_nm[1]))
        if ref_pos_m is None:
            self.ref_pos_m = None
            return
        pos = np.asarray(ref_pos_m, dtype=float)
        if next_ref_pos_m is None:
            nxt = pos[-1] + self.tf_s * vel[-1] + 0.5 * self.tf_s ** 2 * acc[-1]
        else:
            nxt = np.asarray(next_ref_pos_m, dtype=float)
        self.ref_pos_m = np.vstack([pos, nxt[None, :]]).tolist()   # plain floats per tick
        rest = np.all(np.abs(vel) <= REST_SPEED_MPS, axis=1).tolist()
        rest.append(next_ref_pos_m is not None and next_ref_vel_mps is not None and
                    bool(np.all(np.abs(np.asarray(next_ref_vel_mps, dtype=float))
                                <= REST_SPEED_MPS)))
        self.rest_ticks = [n for n in range(1, len(rest)) if rest[n]]

    def next_coarse_pos_m(self, coarse_pos_m: Sequence[float],
                          coarse_vel_mps: Sequence[float]) -> tuple[float, float]:
        """Return y_s one tick ahead (x, y) [m]: the exact ZOH step of eq. 3, torque held."""
        (ax0, ax1, bx), (ay0, ay1, by) = self._coarse_row
        return (ax0 * coarse_pos_m[0] + ax1 * coarse_vel_mps[0] + bx * self.torque_nm[0],
                ay0 * coarse_pos_m[1] + ay1 * coarse_vel_mps[1] + by * self.torque_nm[1])

    def arrival_targets_m(self, j: int, coarse_pos_m: Sequence[float],
                          coarse_vel_mps: Sequence[float]) -> Optional[tuple[list, list]]:
        """
        Return per axis the targets r(j+1) .. r(m) up to the next rest tick m, or None.

        m is the first tick of the period after j, within ARRIVAL_WINDOW, at which ref rests;
        y_s is stepped exactly (eq. 3's ZOH) under the held torque from the measured state.
        """
        m = next((n for n in self.rest_ticks if j < n <= j + ARRIVAL_WINDOW), None)
        if m is None or m == j + 1:
            return None          # none ahead, or the next tick itself: the one-step inverse
        (ax0, ax1, bx), (ay0, ay1, by) = self._coarse_row
        (vx0, vx1, cx), (vy0, vy1, cy) = self._coarse_vel_row
        ux, uy = self.torque_nm
        px, py = coarse_pos_m
        wx, wy = coarse_vel_mps
        out_x, out_y = [], []
        for n in range(j + 1, m + 1):
            px, wx = ax0 * px + ax1 * wx + bx * ux, vx0 * px + vx1 * wx + cx * ux
            py, wy = ay0 * py + ay1 * wy + by * uy, vy0 * py + vy1 * wy + cy * uy
            r = self.ref_pos_m[n]
            out_x.append(r[0] - px)
            out_y.append(r[1] - py)
        return out_x, out_y

    def tick(self, j: int, ref_pos_m: Sequence[float], ref_vel_mps: Sequence[float],
             coarse_pos_m: Sequence[float], coarse_vel_mps: Sequence[float],
             fine_pos_m: Sequence[float], fine_vel_mps: Optional[Sequence[float]] = None
             ) -> tuple[np.ndarray, tuple[float, float]]:
        """
        Return (fine command (x, y) [m], coarse acceleration (x, y) [m/s^2]) for tick j.

        Target y_f_bar = ref - y_s (eq. 1). Exact mode (begin_period had the positions and
        fine_vel_mps is given): the one-step inverse onto ref(i+1) - y_s(i+1). Otherwise the
        continuous feedforward: velocity ref' - y_s', acceleration the tick-mean ref
        acceleration minus the coarse acceleration of eq. 3 under the held torque.
        """
        acc_c = (coarse_acceleration_mps2(self.coarse_axes[0], coarse_vel_mps[0],
                                          self.torque_nm[0]),
                 coarse_acceleration_mps2(self.coarse_axes[1], coarse_vel_mps[1],
                                          self.torque_nm[1]))
        if self.ref_pos_m is not None and fine_vel_mps is not None:
            ahead = self.arrival_targets_m(j, coarse_pos_m, coarse_vel_mps)
            if ahead is not None:      # its first targets are r(j+1), the same ZOH step
                nxt = (ahead[0][0], ahead[1][0])
            else:
                nxt_c = self.next_coarse_pos_m(coarse_pos_m, coarse_vel_mps)
                nxt_r = self.ref_pos_m[j + 1]
                nxt = (nxt_r[0] - nxt_c[0], nxt_r[1] - nxt_c[1])
            cmd = self.controller.step_exact(nxt, fine_pos_m, fine_vel_mps, ahead)
            return cmd, acc_c
        a_ff = self.acc_ff_mps2[j]
        cmd = self.controller.step(
            (ref_pos_m[0] - coarse_pos_m[0], ref_pos_m[1] - coarse_pos_m[1]),
            (ref_vel_mps[0] - coarse_vel_mps[0], ref_vel_mps[1] - coarse_vel_mps[1]),
            (a_ff[0] - acc_c[0], a_ff[1] - acc_c[1]), fine_pos_m)
        return cmd, acc_c
