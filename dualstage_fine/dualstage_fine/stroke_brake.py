"""
Braking envelope of the fine stage: commands after which the plant can still stop in its stroke.

A target clamped to the stroke (a safe stop: the coarse stage brakes away from a held
reference) can reach it at speed; the one-step inverse then lands on it and the stage runs
past it, since a position command cannot stop the plant within a tick. This module keeps the
plant's own state (position y [m], velocity v [m/s]) inside a set from which a known braking
law stops it inside the stroke with |y''| <= a_max,f over every tick, and moves a command that
would leave that set to the nearest one that does not.

Braking laws (one per rate mu_j in (0, 1)): the held command u = y + k_j v, from the measured
state every tick. Eq. 6 depends on u - y and y' only, so under the ZOH step
(dualstage_common.fine_model) the law gives exactly
    v(n+1) = mu_j v(n),            mu_j = A11 + B1 k_j,
    y(n+1) = y(n) + delta_j v(n),  delta_j = A01 + B0 k_j      (A00 + B0 = 1, A10 + B1 = 0)
so y(n) runs monotonically from y to y + gamma_j v, gamma_j = delta_j / (1 - mu_j), and the
stage comes to rest there. Inside tick n the acceleration is rho_j(t) v(n), rho_j(t) = c1(t) +
d(t) k_j (the acceleration row of ZohInverse at t; the y terms cancel), so with A_j an upper
bound of |rho_j| over the tick (its M + 1 samples plus the chord excursion bound of
ZohInverse on the oscillator amplitude sigma_j |v|), |y''| <= A_j |v(n)| <= A_j |v|. Hence
the set
    S_j = {|v| <= V_j = a_max,f / A_j,  |y| <= d',  |y + gamma_j v| <= d'}
with d' = d_max,f (1 - STROKE_ROUNDING_MARGIN) - a_max,f Tf^2 / 8 is invariant under law j,
and from it the plant stops with |y(t)| <= d_max,f (between ticks the position leaves the
larger of its end values by at most a_max,f Tf^2 / 8) and |y''| <= a_max,f. The envelope is the
union of the S_j. A command u is admitted when x(i+1) = A x(i) + B u lies in it: per law three
intervals of u (x(i+1) is affine in u). Recursion: if x(i) lies in S_j, law j's own command
puts x(i+1) in S_j, so an admitted command exists at every tick once the state is inside.
The union approximates the quadratic envelope |y| + v^2 / (2 a_max,f) <= d_max,f; the stopping
distance is about twice the ideal one (the law's acceleration decays with v, and the command
hold's ripple, about w_f^2 |v| Tf / 2, takes its share of a_max,f).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dualstage_fine.zoh_inverse import ZohInverse

# [-] the braking laws' velocity rates mu_j = 1 - r_j, r_j geometric in [R_MIN, R_MAX]
RATE_MIN = 0.002
RATE_MAX = 0.95
RATE_COUNT = 24
# [-] the intervals aim this much inside each set: a next state on a set's edge is exact only
# to rounding, and the plant's own step (another float path) must find it inside
INTERVAL_MARGIN = 1e-9


@dataclass(frozen=True)
class BrakeLaw:
    """One braking law u = y + gain v: its rate, stop distance factor and speed bound."""

    gain_s: float          # k_j [s]: u = y + k_j v
    rate: float            # mu_j [-]: v(n+1) = mu_j v(n)
    stop_gain_s: float     # gamma_j [s]: the stage rests at y + gamma_j v
    speed_bound_mps: float  # V_j [m/s]: |v| <= V_j keeps |y''| <= a_max,f while it brakes


class StrokeBrake:
    """One fine axis: the braking envelope and the admitted command nearest a wanted one."""

    def __init__(self, inverse: ZohInverse, stroke_bound_m: float) -> None:
        ax = inverse.axis
        if not 0.0 < stroke_bound_m <= ax.stroke_m:
            raise ValueError(f'stroke_bound_m must be in (0, {ax.stroke_m}], '
                             f'got {stroke_bound_m}')
        self.inverse = inverse
        self.a_max_mps2 = float(ax.a_max_mps2)
        self.bound_m = float(stroke_bound_m) - self.a_max_mps2 * inverse.tf_s ** 2 / 8.0
        if not self.bound_m > 0.0:
            raise ValueError('fine stroke too small for a_max,f Tf^2 / 8')
        a, b = inverse.a_matrix, inverse.b_vector
        self._a = (float(a[0, 0]), float(a[0, 1]), float(a[1, 0]), float(a[1, 1]))
        self._b = (float(b[0]), float(b[1]))
        if not self._b[1] > 0.0:
            raise ValueError(f'fine plant: B[1] = {b[1]} is not > 0')
        w, z = float(ax.omega_radps), float(ax.zeta)
        c, d = inverse.acceleration_rows
        laws = []
        for r in np.geomspace(RATE_MIN, RATE_MAX, RATE_COUNT):
            mu = 1.0 - float(r)
            k = (mu - self._a[3]) / self._b[1]
            delta = self._a[1] + self._b[0] * k
            rho = c[:, 1] + d * k            # y'' per unit v at t_m
            sigma = math.hypot(rho[0], (-w * w - 2.0 * z * w * rho[0]) / w)
            peak = float(np.abs(rho).max()) + inverse.excursion_per_amplitude * sigma
            laws.append(BrakeLaw(k, mu, delta / (1.0 - mu), self.a_max_mps2 / peak))
        # the fastest-stopping law first: the one a state uses when several admit it
        self.laws = tuple(sorted(laws, key=lambda law: law.stop_gain_s))

    def law_of(self, pos_m: float, vel_mps: float) -> BrakeLaw | None:
        """Return the first law whose set S_j holds (pos, vel), or None (outside the envelope)."""
        d = self.bound_m
        if abs(pos_m) > d:
            return None
        for law in self.laws:
            if abs(vel_mps) <= law.speed_bound_mps \
                    and abs(pos_m + law.stop_gain_s * vel_mps) <= d:
                return law
        return None

    def admits(self, pos_m: float, vel_mps: float) -> bool:
        """Return whether the state (pos, vel) lies in the braking envelope."""
        return self.law_of(pos_m, vel_mps) is not None

    def law_command(self, law: BrakeLaw, pos_m: float, vel_mps: float) -> float:
        """Return law j's command u = y + k_j v [m]."""
        return pos_m + law.gain_s * vel_mps

    def intervals(self, pos_m: float, vel_mps: float) -> list[tuple[float, float]]:
        """Return the intervals of u whose next state lies in some S_j (empty ones omitted)."""
        a00, a01, a10, a11 = self._a
        b0, b1 = self._b
        p0 = a00 * pos_m + a01 * vel_mps         # x(i+1) = (p0 + b0 u, v0 + b1 u)
        v0 = a10 * pos_m + a11 * vel_mps
        d = self.bound_m * (1.0 - INTERVAL_MARGIN)
        lo_p, hi_p = (-d - p0) / b0, (d - p0) / b0
        out = []
        for law in self.laws:
            vb = law.speed_bound_mps * (1.0 - INTERVAL_MARGIN)
            lo = max(lo_p, (-vb - v0) / b1)
            hi = min(hi_p, (vb - v0) / b1)
            g = b0 + law.stop_gain_s * b1
            s0 = p0 + law.stop_gain_s * v0
            if g > 0.0:
                lo, hi = max(lo, (-d - s0) / g), min(hi, (d - s0) / g)
            elif g < 0.0:
                lo, hi = max(lo, (d - s0) / g), min(hi, (-d - s0) / g)
            elif abs(s0) > d:
                continue
            if lo <= hi:
                out.append((lo, hi))
        return out
