"""
When the fine loop's one-step inverse never clips: the exact condition on the fine target.

The fine stage (eq. 6) under the one-step inverse of its ZOH model (zoh_inverse) puts y_f on
the target r(i) = ref(i) - y_s(i) at every tick, and the beam on the target at its arrival
tick, as long as ZohInverse.safe_command leaves the command alone. This module gives that
condition in terms of the target sequence alone.

Translation invariance (A00 + B0 = 1, A10 + B1 = 0: eq. 6 depends on u - y and y' only) makes
everything in tick i a function of two numbers: the target's mean speed over the tick,
s(i) = (r(i+1) - r(i)) / Tf, and the plant's velocity v(i). Unclipped, the one-step command is
u(i) = r(i) + (s(i) Tf - A01 v(i)) / B0, and the exact ZOH step gives
    v(i+1) = p v(i) + g s(i),    p = A11 - B1 A01 / B0 (the sampling zero; -0.744),
                                 g = B1 Tf / B0 (1.687 with the defaults).
On a ramp the velocity at the ticks settles at kappa s, kappa = g / (1 - p) (0.967: inside
the tick the velocity ripples around s under the held command). With q(i) = v(i) - kappa s(i),
the plant's velocity lead over the coming tick's target speed,
    q(i+1) = p q(i) - kappa (s(i+1) - s(i)),    q = 0 at rest on a target,
so q is the target's speed change filtered by the alternating pole p. The acceleration inside
tick i is then a(t) = g_s(t) s(i) + g_q(t) q(i), t in [0, Tf], both linear in the ZOH solution:
g_q(t) = c_v(t) - d(t) A01 / B0 (the acceleration per unit of velocity with the target at
rest; up to 2567 /s at t = 0 with the defaults: the inverse answers a speed change within one
tick) and g_s(t) = kappa g_q(t) + d(t) Tf / B0 (the command hold's ripple at constant speed,
about w_f^2 Tf / 2). safe_command leaves a command alone iff its amplitude or peak bound is
within a_max,f (`clip_free`, the same test on the same numbers), and with the constant bounds
G_s, G_q of |g_s|, |g_q| over the tick (the samples of ZohInverse plus its chord excursion)
    G_s |s(i)| + G_q |q(i)| <= a_max,f         (sufficient, linear)
keeps it so (G_s = 226 /s, G_q = 2567 /s with the defaults). A ramp (q = 0) is clip-free at
least up to |s| <= a_max,f / G_s (0.44 m/s); a constant
target acceleration A gives q -> -kappa A Tf / (1 - p) (0.55 A Tf): a(t) about 1.4 A.

What this means for the governor: r = ref - y_s, and the governor knows ref only; the coarse
stage's part of q is driven by y_s'' (|q_ys| <= a_bound,s Tf / (1 - |p|) for a bounded y_s''
of any sign pattern: 0.076 m/s with the defaults, G_q times it 194 m/s^2 > a_max,f), and its
part of s by y_s', which the MPC bounds by v_max,s only. No check on ref alone can keep the
inverse clip-free; docs/internals.md (Arrivals as a guarantee) says what would.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from dualstage_fine.zoh_inverse import ZohInverse


@dataclass(frozen=True)
class TickState:
    """One tick of the unclipped loop: target speed s [m/s], plant velocity v [m/s], a bound."""

    speed_mps: float
    vel_mps: float
    clip_free: bool        # safe_command leaves the one-step command of this tick alone
    peak_bound_mps2: float  # ZohInverse's bound on max |y''| over the tick


class DeadbeatBound:
    """One fine axis: the constants p, G_s, G_q and the exact clip-free test."""

    def __init__(self, inverse: ZohInverse) -> None:
        self.inverse = inverse
        self.tf_s = inverse.tf_s
        a, b = inverse.a_matrix, inverse.b_vector
        a01, a11, b0, b1 = float(a[0, 1]), float(a[1, 1]), float(b[0]), float(b[1])
        self.pole = a11 - b1 * a01 / b0                     # p
        self.speed_input = b1 * self.tf_s / b0              # g
        self.ramp_ratio = self.speed_input / (1.0 - self.pole)   # kappa
        c, d = inverse.acceleration_rows
        c_vel = c[:, 1]
        g_q = c_vel - d * a01 / b0                          # a per unit q (s = 0)
        g_s = self.ramp_ratio * g_q + d * self.tf_s / b0    # a per unit s (q = 0)
        ax = inverse.axis
        w, z = float(ax.omega_radps), float(ax.zeta)

        def amp(g0: float, vel: float) -> float:           # S per unit input at t = 0
            return math.hypot(g0, (-w * w * vel - 2.0 * z * w * g0) / w)

        exc = inverse.excursion_per_amplitude
        self.speed_gain_ps = (float(np.abs(g_s).max())
                              + exc * amp(float(g_s[0]), self.ramp_ratio))          # G_s
        self.lead_gain_ps = float(np.abs(g_q).max()) + exc * amp(float(g_q[0]), 1.0)   # G_q

    def command_m(self, speed_mps: float, vel_mps: float) -> float:
        """Return the one-step command relative to the plant's position, u - y [m]."""
        return self.inverse.command_to(speed_mps * self.tf_s, 0.0, vel_mps)

    def tick(self, speed_mps: float, vel_mps: float) -> TickState:
        """Return the tick from the plant on its target at velocity v, target speed s."""
        inv, a_max = self.inverse, self.inverse.axis.a_max_mps2
        u = self.command_m(speed_mps, vel_mps)
        free = (inv.amplitude_mps2(0.0, vel_mps, u) <= a_max
                or inv.peak_acceleration_mps2(0.0, vel_mps, u) <= a_max)
        return TickState(speed_mps, vel_mps, free, inv.peak_acceleration_mps2(0.0, vel_mps, u))

    def linear_bound_mps2(self, speed_mps: float, vel_mps: float) -> float:
        """Return G_s |s| + G_q |q| [m/s^2], q = v - kappa s: a bound of the tick's peak |y''|."""
        return (self.speed_gain_ps * abs(speed_mps)
                + self.lead_gain_ps * abs(vel_mps - self.ramp_ratio * speed_mps))

    def along(self, targets_m: Sequence[float], vel0_mps: float = 0.0) -> list[TickState]:
        """
        Return the ticks of the unclipped loop along r(0..n) from the plant on r(0) at vel0.

        The velocity follows v(i+1) = p v(i) + g s(i), valid while every earlier tick
        is clip-free; the caller reads the first tick that is not.
        """
        r = np.asarray(targets_m, dtype=float)
        p, v, out = self.pole, float(vel0_mps), []
        for i in range(len(r) - 1):
            s = (float(r[i + 1]) - float(r[i])) / self.tf_s
            out.append(self.tick(s, v))
            v = p * v + self.speed_input * s
        return out
