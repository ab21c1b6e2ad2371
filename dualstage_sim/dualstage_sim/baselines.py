"""
Baselines for the bench: what the machine does without the coordinated control.

(a) fine_only_bound: ref at the fine limits (v_max,f, a_max,f), the stroke ignored: a lower
    bound on any inspection time, the coarse stage never moves.
(b) coarse_only_bound: a single-stage machine, bang-bang at the coarse limits (v_max,s and
    the acceleration the torque guarantees at v_max,s, (L u_max - b_s v_max) / J_s), stopping
    at each target.
(c) UngovernedReference: the unslowed ref (at v_ref, a_ref as the governor starts from), split
    by the FIR of eq. 10 into ys_bar, handed to the MPC with the stroke rows disabled (the
    horizon's stroke bound set to STROKE_ROWS_OFF_M, so rows 25f-25i never bind) and no
    feasibility check: no governor.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dualstage_common.horizon import AxisHorizon, CoarseHorizon, CoarseStep, GovernorStatus
from dualstage_common.pattern import Pattern
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.fir import filter_valid, fir_taps
from dualstage_governor.profile import nominal_reference, ref_limits, Route

STROKE_ROWS_OFF_M = 1.0e3     # a stroke bound no ref - y_s reaches: rows 25f-25i inactive


@dataclass(frozen=True)
class Bound:
    """An analytic baseline: inspection time [s] and max |ref - y_s| / d_max,f."""

    inspection_time_s: float
    max_fine_stroke_ratio: float


def _route_time_s(pattern: Pattern, v_mps: np.ndarray, a_mps2: np.ndarray) -> float:
    route = Route.build(pattern.targets_m, pattern.dwell_s, v_mps, a_mps2)
    _, arrivals = nominal_reference(route)
    return float(arrivals[-1][0] + pattern.dwell_s[-1])


def fine_only_bound(plant: PlantConfig, pattern: Pattern) -> Bound:
    """Baseline (a): bang-bang moves at the fine limits; the coarse stage stays on P(0)."""
    v = np.array([f.v_max_mps for f in plant.fine])
    a = np.array([f.a_max_mps2 for f in plant.fine])
    stroke = np.array([f.stroke_m for f in plant.fine])
    ratio = float(np.max(np.abs(pattern.targets_m - pattern.targets_m[0]) / stroke))
    return Bound(_route_time_s(pattern, v, a), ratio)


def coarse_only_bound(plant: PlantConfig, pattern: Pattern) -> Bound:
    """Baseline (b): bang-bang moves at the coarse limits, the beam fixed to the table."""
    v = np.array([c.v_max_mps for c in plant.coarse])
    a = np.array([(c.gain_n_per_nm * c.u_max_nm - c.damping_nspm * c.v_max_mps)
                  / c.inertia_kg for c in plant.coarse])
    return Bound(_route_time_s(pattern, v, a), 0.0)


class UngovernedReference:
    """
    Baseline (c): the unslowed ref and its FIR split, step by step, with no feasibility check.

    Same data contract as the Governor (a CoarseStep per coarse step k), so the closed loop
    and the MPC are unchanged. ref before t = 0 rests on P(0). The terminal state is
    (ys_bar(k+N), the FIR of ref's velocity at the same tick) with the governor's box sizes.
    FINISHED once ref rests on the last target and the FIR window has passed it.
    """

    def __init__(self, plant: PlantConfig, cfg: GovernorConfig, pattern: Pattern) -> None:
        timing = plant.timing
        self.nf, self.n = timing.nf, timing.horizon_n
        self.cfg = cfg
        v, a = ref_limits(plant, cfg.ref_accel_share)     # what the governor starts from
        route = Route.build(pattern.targets_m, pattern.dwell_s, v, a)
        ref, arrivals = nominal_reference(route)
        t_done = arrivals[-1][0] + float(pattern.dwell_s[-1])
        self.done_step = int(math.ceil((t_done + cfg.n_fir * timing.tf_s) / timing.ts_s))
        n_fir = cfg.n_fir
        last_tick = (self.done_step + self.n + 2) * self.nf + n_fir
        ticks = np.arange(-n_fir, last_tick + n_fir + 1)
        pos, vel, acc = ref.sample(np.maximum(ticks, 0) * timing.tf_s)
        vel[ticks < 0] = 0.0
        acc[ticks < 0] = 0.0
        self._offset = n_fir                      # array index of tick 0
        self._pos, self._vel, self._acc = pos, vel, acc
        taps = fir_taps(n_fir)
        self._ys_bar = filter_valid(pos, taps)    # index i: tick i (window centred on it)
        self._ys_bar_vel = filter_valid(vel, taps)
        self._stroke_bound = [plant.fine[i].stroke_m - plant.intersample_margin_m(a)
                              for i, a in enumerate(('x', 'y'))]
        self.k = 0

    def _bounds(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = (m - 1) * self.nf, m * self.nf
        window = self._pos[max(lo, 0) + self._offset:hi + self._offset + 1]
        return window.max(axis=0), window.min(axis=0)

    def step(self) -> CoarseStep:
        """Return the CoarseStep of coarse step k and advance k."""
        k, nf, n = self.k, self.nf, self.n
        i0 = k * nf + self._offset
        sl = slice(i0, i0 + nf)
        bounds = [self._bounds(m) for m in range(k + 1, k + n + 2)]
        rmax = np.array([b[0] for b in bounds])
        rmin = np.array([b[1] for b in bounds])
        ys = np.array([self._ys_bar[m * nf] for m in range(k + 1, k + n + 1)])
        term_vel = self._ys_bar_vel[(k + n) * nf]
        axes = [AxisHorizon(ys[:, a].copy(), rmax[:, a].copy(), rmin[:, a].copy(),
                            np.array([ys[-1, a], term_vel[a]]), self.cfg.delta_pos_m,
                            self.cfg.delta_vel_mps, STROKE_ROWS_OFF_M) for a in range(2)]
        period = self._bounds(k + 1)
        status = GovernorStatus.FINISHED if k >= self.done_step else GovernorStatus.NOMINAL
        self.k += 1
        return CoarseStep(k, self._pos[sl].copy(), self._vel[sl].copy(), self._acc[sl].copy(),
                          period[0], period[1], CoarseHorizon(k, *axes), status,
                          next_ref_pos_m=self._pos[i0 + nf].copy(),
                          next_ref_vel_mps=self._vel[i0 + nf].copy())
