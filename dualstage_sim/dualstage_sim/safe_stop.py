"""
The plant-side safety layer: what the drives do when a command stream goes silent.

A real dual-stage machine has a command watchdog in each servo amplifier and a safety
controller above them; the sim node plays that role. When it declares a fault (a command
stream or the governor silent for longer than its watchdog), it stops taking the controllers'
word for the faulty stage and drives the plants itself, tick by tick, with the inputs below:

- coarse stage: braking, the torque that stops the axis in one fine tick Tf, clipped to
  +-u_max,s (so the torque limit (5b) holds by construction and the axis stops in at most
  J_s v / (L u_max,s) + Tf);
- fine stage, ``hold``: the last command stays applied (the beam stays where the fine stage
  put it);
- fine stage, ``neutral``: the command moves to 0 along a rate- and acceleration-limited
  ramp (``NeutralRamp``) slow enough that the fine plant (eq. 6) stays inside its speed and
  acceleration limits, then stays at 0.

The faults and who acts are listed in docs/operations.md ("What happens when").
"""

from __future__ import annotations

import enum
import math

import numpy as np

from dualstage_common.plant_config import CoarseAxisConfig, FineAxisConfig
from dualstage_common import coarse_model

# Share of the fine limits the neutral ramp may use. The command staircase (ZOH at Tf) makes
# the plant accelerate by up to w^2 * (command step) at the start of a tick, on top of the
# ramp's own acceleration, and the second-order response overshoots by a few per cent; a
# quarter of each limit leaves room for both (checked by tests/test_safe_stop.py).
NEUTRAL_LIMIT_SHARE = 0.25
AT_REST_MPS = 1e-6          # |velocity| below which a stage counts as stopped [m/s]
AT_REST_M = 1e-6            # |fine position - command| below which it has settled [m]


class Fault(enum.IntEnum):
    """Why the sim took over; values are those of dualstage_msgs/StageState FAULT_*."""

    NONE = 0
    COARSE_CMD = 1      # no coarse_cmd within the watchdog: mpc silent
    FINE_CMD = 2        # no fine_cmd within the watchdog: fine silent
    GOVERNOR = 3        # no coarse_ref within the watchdog: governor silent


class FineAction(enum.Enum):
    """What the fine stage does during a safe stop."""

    TRACK = 'track'       # the fine node is alive: keep applying its commands
    HOLD = 'hold'         # keep the last fine command
    NEUTRAL = 'neutral'   # ramp the fine command to 0


def fine_action_for(fault: Fault) -> FineAction:
    """
    Return the fine stage's safe action for a fault.

    mpc silent: the fine stage holds (the fine node, in lockstep, waits for the torque anyway);
    fine silent: the fine stage goes to neutral; governor silent: the fine node keeps running
    and holds the last reference itself (dualstage_fine.fine_node), so its commands are kept.
    """
    return {Fault.COARSE_CMD: FineAction.HOLD, Fault.FINE_CMD: FineAction.NEUTRAL,
            Fault.GOVERNOR: FineAction.TRACK}[fault]


class CoarseBrake:
    """Braking torque of one coarse axis: stop within one tick, clipped to +-u_max,s."""

    def __init__(self, axis: CoarseAxisConfig, tf_s: float) -> None:
        self.axis = axis
        self.a, self.b = coarse_model.discretize(axis, tf_s)      # eq. 4a at Tf

    def torque_nm(self, pos_m: float, vel_mps: float) -> float:
        """Return the torque [N m] that brings the velocity to 0 over one tick, clipped."""
        u = -float(self.a[1] @ np.array([pos_m, vel_mps])) / float(self.b[1])
        if not math.isfinite(u):
            return 0.0
        return min(max(u, -self.axis.u_max_nm), self.axis.u_max_nm)

    def stop_time_bound_s(self, vel_mps: float, tf_s: float) -> float:
        """Upper bound on the time to stop from vel_mps at full braking torque [s]."""
        # damping only helps: J v' = -L u_max - b v gives |v| falling at least L u_max / J
        decel = self.axis.gain_n_per_nm * self.axis.u_max_nm / self.axis.inertia_kg
        return abs(vel_mps) / decel + 2.0 * tf_s


class NeutralRamp:
    """
    Rate- and acceleration-limited command ramp of one fine axis to 0 [m].

    Each tick the command moves by delta with |delta| <= v_c Tf and |delta - previous delta|
    <= a_c Tf^2, where v_c = share min(v_max,f, a_max,f / (w_f^2 Tf)) (a command step delta
    accelerates the plant by up to w_f^2 delta at once) and a_c = share a_max,f; near 0 it
    brakes at a_c so that it arrives at rest.
    """

    def __init__(self, axis: FineAxisConfig, tf_s: float, start_m: float,
                 share: float = NEUTRAL_LIMIT_SHARE) -> None:
        self.tf_s = float(tf_s)
        self.v_c = share * min(axis.v_max_mps, axis.a_max_mps2 / (axis.omega_radps ** 2 * tf_s))
        self.a_c = share * axis.a_max_mps2
        self.command_m = float(start_m)
        self._step_m = 0.0

    @property
    def done(self) -> bool:
        """Return True once the command is 0 and no longer moving."""
        return self.command_m == 0.0 and self._step_m == 0.0

    def next_m(self) -> float:
        """Advance the ramp by one tick and return the command to hold over it [m]."""
        e = -self.command_m
        tf, dv = self.tf_s, self.a_c * self.tf_s ** 2
        if abs(e) <= dv and abs(self._step_m) <= dv:
            step = e                                   # last small step onto 0
        else:
            v_des = math.copysign(min(self.v_c, math.sqrt(2.0 * self.a_c * abs(e))), e)
            step = min(max(v_des * tf, self._step_m - dv), self._step_m + dv)
        self._step_m = step
        self.command_m = 0.0 if step == e else self.command_m + step
        return self.command_m

    def duration_bound_s(self) -> float:
        """Upper bound on the ramp's duration [s] from its start."""
        # cruise dist / v_c, speeding up and slowing down v_c / a_c each; the discrete ramp
        # loses at most one tick at each of its 3 phase changes and one at the final snap
        dist = abs(self.command_m)
        return dist / self.v_c + 2.0 * self.v_c / self.a_c + 4.0 * self.tf_s
