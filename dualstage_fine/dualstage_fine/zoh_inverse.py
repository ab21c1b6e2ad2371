"""
Exact one-step inverse of the ZOH fine plant and the commands that hold its acceleration limit.

The fine stage (eq. 6) under a command u held over one tick Tf is exactly
x(i+1) = A x(i) + B u(i), x = (position [m], velocity [m/s]) (dualstage_common.fine_model).
- One-step inverse: the u that puts the position at i+1 exactly on a given value from the
  measured state x(i): u = (y*(i+1) - A[0] x(i)) / B[0] (B[0] > 0 for every admissible plant).
  With one input the velocity at i+1 is what follows; its deviation from the target's decays
  by the plant's sampling zero, A[1, 1] - B[1] A[0, 1] / B[0] (-0.74 with the defaults).
- Acceleration interval: inside the tick, y''(t) = c(t) . x(i) + d(t) u is affine in u (eq. 6:
  y'' = w^2 (u - y) - 2 zeta w y' along the exact motion). At the sample instants
  t_m = m Tf / M, m = 0..M, each |y''(t_m)| <= a_lim is an interval of u; their intersection
  holds the limit at every sample. Between samples a = y'' solves a'' + 2 zeta w a' + w^2 a
  = 0 (eq. 6 differentiated twice under a held u), so it leaves its chord by at most
  max |a''| h^2 / 8 <= (1 + 2 zeta) w^2 S h^2 / 8 with h = Tf / M and
  S = sqrt(a(0)^2 + (a'(0) / w)^2) >= |a|, |a'| / w, the oscillator's amplitude, which does not
  grow: d(a^2 + a'^2 / w^2)/dt = -4 zeta a'^2 / w <= 0. `safe_command` checks that bound for
  the command it returns and shrinks a_lim by it, so the returned command keeps
  |y''(t)| <= a_max,f for every t in the tick, whenever the interval is not empty. At an
  instant whose gain d(t) is negative the inequality flips; at d(t) = 0 it holds or fails
  whatever u is.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dualstage_common import fine_model
from dualstage_common.plant_config import FineAxisConfig

ACC_SAMPLES = 32           # [-] sample instants per tick of the acceleration interval (M)


class RowGains:
    """
    Rows |offset[m] + gain[m] u| <= a_lim with fixed gains: the interval of u they allow.

    A row with a negative gain flips its inequality; one with gain 0 holds or fails whatever u
    is (then the interval is empty if it fails). The gains' signs are sorted out once, here:
    interval() runs every tick (ZohInverse.acceleration_interval, the arrival plans).
    """

    def __init__(self, gain: np.ndarray) -> None:
        g = np.asarray(gain, dtype=float)
        self._zero = g == 0.0
        self._any_zero = bool(np.any(self._zero))
        self._gain = g[~self._zero]                 # the rows that depend on u
        self._sign = np.sign(self._gain)

    def interval(self, offset: np.ndarray, a_lim_mps2: float) -> tuple[float, float]:
        """Return [lo, hi] of u holding every row at a_lim (lo > hi: none)."""
        if self._any_zero:
            if np.any(np.abs(offset[self._zero]) > a_lim_mps2):
                return math.inf, -math.inf
            offset = offset[~self._zero]
        if not self._gain.size:
            return -math.inf, math.inf
        lim = self._sign * a_lim_mps2               # a gain < 0 swaps the two bounds
        return (float(np.max((-lim - offset) / self._gain)),
                float(np.min((lim - offset) / self._gain)))


@dataclass(frozen=True)
class SafeCommand:
    """A command [m] and whether the acceleration interval had to move it or was empty."""

    command_m: float
    limited: bool          # the wanted command broke a_max,f somewhere in the tick
    feasible: bool         # some command holds a_max,f over the whole tick from this state


class ZohInverse:
    """One fine axis: the one-step inverse and the acceleration-safe command interval."""

    def __init__(self, axis: FineAxisConfig, tf_s: float, samples: int = ACC_SAMPLES) -> None:
        if not tf_s > 0.0:
            raise ValueError(f'tf_s must be > 0, got {tf_s}')
        if int(samples) != samples or samples < 1:
            raise ValueError(f'samples must be an integer >= 1, got {samples}')
        self.axis = axis
        self.tf_s = float(tf_s)
        a, b = fine_model.discretize(axis, self.tf_s)
        self.a_matrix, self.b_vector = a, b
        if not b[0] > 0.0:
            raise ValueError(f'fine plant: B[0] = {b[0]} is not > 0 (no one-step inverse)')
        # plain floats for the per-tick scalar arithmetic (numpy scalars are slower)
        self._a00, self._a01 = float(a[0, 0]), float(a[0, 1])
        self._a10, self._a11 = float(a[1, 0]), float(a[1, 1])
        self._b0, self._b1 = float(b[0]), float(b[1])
        w, z = axis.omega_radps, axis.zeta
        self._w, self._w2, self._2zw = float(w), float(w * w), float(2.0 * z * w)
        row = np.array([-w * w, -2.0 * z * w])          # y'' = row . x + w^2 u (eq. 6)
        c = [row.copy()]
        d = [w * w]
        for m in range(1, int(samples) + 1):
            phi, gam = fine_model.discretize(axis, self.tf_s * m / samples)
            c.append(row @ phi)
            d.append(float(row @ gam) + w * w)
        self._c = np.array(c)                           # (M+1, 2)
        self._d = np.array(d)                           # (M+1,)
        self._rows = RowGains(self._d)                  # the sample instants' rows in u
        # d(t) > 0 while w_f t is below the step response's first acceleration zero (1.11 at
        # zeta 0.7); beyond it the inequality of that instant flips (RowGains)
        self._c_pos = self._c[:, 0].copy()
        self._c_vel = self._c[:, 1].copy()
        h = self.tf_s / samples
        # chord excursion of y'' per unit of oscillator amplitude S (module docstring)
        self._excursion_per_amp = (1.0 + 2.0 * z) * (w * h) ** 2 / 8.0

    @property
    def acceleration_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (c (M+1, 2), d (M+1,)): y''(t_m) = c[m] . x(i) + d[m] u at t_m = m Tf / M."""
        return self._c, self._d

    @property
    def excursion_per_amplitude(self) -> float:
        """Return the chord excursion bound of y'' between samples per unit amplitude S [-]."""
        return self._excursion_per_amp

    def command_to(self, next_pos_m: float, pos_m: float, vel_mps: float) -> float:
        """Return the u [m] that brings the position from (pos, vel) to next_pos_m in Tf."""
        return (next_pos_m - self._a00 * pos_m - self._a01 * vel_mps) / self._b0

    def next_state(self, pos_m: float, vel_mps: float, u_m: float) -> tuple[float, float]:
        """Return the state after one tick with u held (the exact ZOH step)."""
        return (self._a00 * pos_m + self._a01 * vel_mps + self._b0 * u_m,
                self._a10 * pos_m + self._a11 * vel_mps + self._b1 * u_m)

    def acceleration_interval(self, pos_m: float, vel_mps: float,
                              a_lim_mps2: float) -> tuple[float, float]:
        """Return [lo, hi] of u keeping |y''| <= a_lim at every sample instant (lo > hi: none)."""
        return self._rows.interval(self._c @ np.array([pos_m, vel_mps]), a_lim_mps2)

    def excursion_mps2(self, pos_m: float, vel_mps: float, u_m: float) -> float:
        """Return the bound on how far y'' leaves its sampled chord inside the tick [m/s^2]."""
        return self._excursion_per_amp * self.amplitude_mps2(pos_m, vel_mps, u_m)

    def amplitude_mps2(self, pos_m: float, vel_mps: float, u_m: float) -> float:
        """
        Return S = sqrt(y''^2 + (y''' / w)^2) at the tick's start under u [m/s^2].

        |y''(t)| <= S for the whole tick (S does not grow; module docstring).
        """
        acc = self._w2 * (u_m - pos_m) - self._2zw * vel_mps    # eq. 6
        jerk = -self._w2 * vel_mps - self._2zw * acc             # y''' under a held u
        return math.hypot(acc, jerk / self._w)

    def peak_acceleration_mps2(self, pos_m: float, vel_mps: float, u_m: float) -> float:
        """Return a bound on max |y''| over the tick from (pos, vel) under u [m/s^2]."""
        sampled = self._c_pos * pos_m + self._c_vel * vel_mps + self._d * u_m
        return float(np.abs(sampled).max()) + self.excursion_mps2(pos_m, vel_mps, u_m)

    def safe_command(self, wanted_m: float, pos_m: float, vel_mps: float,
                     a_max_mps2: float) -> SafeCommand:
        """
        Return the command nearest to wanted_m whose tick keeps |y''(t)| <= a_max_mps2.

        If no command can (the stage too fast for its acceleration limit under the hold),
        return the one that minimises the largest sampled |y''| (the interval's midpoint).
        """
        if (self.amplitude_mps2(pos_m, vel_mps, wanted_m) <= a_max_mps2
                or self.peak_acceleration_mps2(pos_m, vel_mps, wanted_m) <= a_max_mps2):
            return SafeCommand(wanted_m, False, True)      # the usual case: nothing to do
        a_lim = a_max_mps2
        u = wanted_m
        for _ in range(3):
            lo, hi = self.acceleration_interval(pos_m, vel_mps, a_lim)
            if lo > hi:
                return SafeCommand(0.5 * (lo + hi), True, False)
            u = min(max(wanted_m, lo), hi)
            if self.peak_acceleration_mps2(pos_m, vel_mps, u) <= a_max_mps2:
                return SafeCommand(u, u != wanted_m, True)
            a_lim = a_max_mps2 - 1.01 * self.excursion_mps2(pos_m, vel_mps, u)
        lo, hi = self.acceleration_interval(pos_m, vel_mps, a_lim)
        return SafeCommand(u, True, lo <= hi)
