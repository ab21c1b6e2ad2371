"""Discrete fine-stage PID on y_f_bar = ref - y_s (eq. 1) with model feedforward (eq. 6)."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from dualstage_common.plant_config import FineAxisConfig, PlantConfig
from dualstage_fine.config import FinePidConfig
from dualstage_common.fine_model import admissible_command_bound_m, inverse_command_m
from dualstage_fine.arrival_plan import ArrivalPlanner
from dualstage_fine.stroke_brake import StrokeBrake
from dualstage_fine.zoh_inverse import ZohInverse


# A target is clamped this much inside the stroke (relative): the exact inverse puts y_f(i+1)
# on the target to float precision only (about 1e-16 relative), and a target clamped to the
# stroke itself (a safe stop: the coarse stage brakes away from a held reference) must not
# leave the plant 4e-16 beyond its limit. 1e-12 of 10 mm is 10 fm.
STROKE_ROUNDING_MARGIN = 1e-12


def _clip(value: float, bound: float) -> float:
    return -bound if value < -bound else (bound if value > bound else value)


class FineController:
    """
    One fine axis: u_f = feedforward + kp e + I + D, clamped, every Tf.

    e = target - measured [m], with target = ref - y_s (eq. 1). The target is first clamped
    into the fine limits (|y| <= d_max,f, |y'| <= v_max,f, |y''| <= a_max,f); the feedforward is
    the inverse of eq. 6, u = y + 2 zeta/w y' + y''/w^2, evaluated at the middle of the coming
    tick (the zero-order hold's average of a command that varies linearly over the tick, which
    removes the hold's half-tick lag). The command is clamped to command_limit_scale times the
    largest command an admissible target needs (fine_model.admissible_command_bound_m), so the
    stage is never driven harder than a target inside its limits requires. The derivative is
    filtered, kd s / (tau s + 1) discretised by backward Euler; the integrator is forward Euler
    with back-calculation anti-windup, I += Tf (ki e + (u - u_unclamped) / T_t), and is itself
    kept inside the command clamp.
    """

    def __init__(self, axis: FineAxisConfig, tf_s: float, cfg: FinePidConfig) -> None:
        if not tf_s > 0.0:
            raise ValueError(f'tf_s must be > 0, got {tf_s}')
        self.axis = axis
        self.tf_s = float(tf_s)
        self.cfg = cfg
        self.command_limit_m = cfg.command_limit_scale * admissible_command_bound_m(axis)
        tau = cfg.derivative_filter_s
        self._d_pole = tau / (tau + self.tf_s)
        self._d_gain = cfg.kd_s / (tau + self.tf_s)
        self.inverse = ZohInverse(axis, self.tf_s)
        self.target_bound_m = axis.stroke_m * (1.0 - STROKE_ROUNDING_MARGIN)  # [m] target clamp
        self.brake = StrokeBrake(self.inverse, self.target_bound_m)
        self.planner = ArrivalPlanner(self.inverse, axis.a_max_mps2, self.target_bound_m)
        self.reset()

    def reset(self) -> None:
        """Forget the integrator, the derivative filter and the previous error."""
        self.integral_m = 0.0
        self.derivative_m = 0.0
        self.last_command_m = 0.0
        self.saturated = False
        self.acc_limited = 0       # ticks whose command the acceleration interval moved
        self.acc_infeasible = 0    # ticks from which no command could hold a_max,f
        self.brake_limited = 0     # ticks whose command the braking envelope moved
        self.brake_outside = 0     # ticks that started outside the braking envelope
        self.planner.reset()
        self._prev_error_m: float | None = None
        self._pred_m: float | None = None      # step_exact: the model's y_f(i+1)

    def step(self, target_m: float, target_vel_mps: float, target_acc_mps2: float,
             measured_m: float) -> float:
        """Return the command u_f [m] to hold over the coming tick Tf."""
        ax = self.axis
        pos = _clip(float(target_m), self.target_bound_m)
        vel = _clip(float(target_vel_mps), ax.v_max_mps)
        acc = _clip(float(target_acc_mps2), ax.a_max_mps2)
        error = pos - float(measured_m)
        if self._prev_error_m is not None:
            self.derivative_m = (self._d_pole * self.derivative_m
                                 + self._d_gain * (error - self._prev_error_m))
        self._prev_error_m = error
        feedforward = 0.0
        if self.cfg.feedforward:
            h = 0.5 * self.tf_s
            feedforward = inverse_command_m(ax, pos + h * vel + 0.5 * h * h * acc,
                                            vel + h * acc, acc)
        unclamped = feedforward + self.cfg.kp * error + self.integral_m + self.derivative_m
        command = _clip(unclamped, self.command_limit_m)
        self.saturated = command != unclamped
        self.integral_m = _clip(
            self.integral_m + self.tf_s * (self.cfg.ki_per_s * error
                                           + self.cfg.antiwindup_per_s * (command - unclamped)),
            self.command_limit_m)
        self.last_command_m = command
        return command

    def step_exact(self, next_target_m: float, measured_m: float,
                   measured_vel_mps: float,
                   arrival_targets_m: Optional[Sequence[float]] = None) -> float:
        """
        Return the command u_f [m] for the coming tick from the target of tick i+1.

        The feedforward is the exact one-step inverse of the ZOH plant (zoh_inverse): from the
        measured state (y_f, y_f')(i) it puts y_f(i+1) on the target of i+1, so the model's
        beam error at every tick is zero. The P and D terms act on top of it on the model's
        miss, e = y_f,predicted(i) - y_f(i) (the one-step prediction from the previous state
        and command): zero while the model is exact, whatever the limits did to the command,
        and a damping of a model error's transient otherwise. No integral: eq. 6 has unit DC
        gain whatever w_f and zeta_f, so the inverse from the measured state leaves no static
        offset, and an integral of transient misses would leave one. The command
        is then clamped to the command limit and moved into the interval that holds the
        plant's own acceleration within a_max,f over the whole tick
        (ZohInverse.safe_command); after such a move the inverse recovers the target from the
        next measured state.

        arrival_targets_m: the targets of the coming ticks up to an arrival (ref at rest) a few
        ticks ahead, the first one next_target_m. The feedforward is then the first command
        of arrival_plan's plan: the exact tracking when every tick of it holds a_max,f, else
        commands chosen so that the arrival's own one-step inverse does (the beam exactly on
        the target at the arrival); with no such plan, the one-step inverse as without them.
        """
        ax = self.axis
        nxt = _clip(float(next_target_m), self.target_bound_m)
        meas, meas_v = float(measured_m), float(measured_vel_mps)
        error = (self._pred_m - meas) if self._pred_m is not None else 0.0
        if self._prev_error_m is not None:
            self.derivative_m = (self._d_pole * self.derivative_m
                                 + self._d_gain * (error - self._prev_error_m))
        self._prev_error_m = error
        feedforward = 0.0
        if self.cfg.feedforward:
            plan = None
            if arrival_targets_m is not None and len(arrival_targets_m) > 1:
                bound = self.target_bound_m
                plan = self.planner.plan(meas, meas_v, [nxt] + [
                    _clip(float(r), bound) for r in arrival_targets_m[1:]])
            feedforward = plan.commands_m[0] if plan is not None else \
                self.inverse.command_to(nxt, meas, meas_v)
        unclamped = feedforward + self.cfg.kp * error + self.derivative_m
        limited = _clip(unclamped, self.command_limit_m)
        safe = self.inverse.safe_command(limited, meas, meas_v, ax.a_max_mps2)
        command = self._braked(_clip(safe.command_m, self.command_limit_m), meas, meas_v)
        self.acc_limited += int(safe.limited)
        self.acc_infeasible += int(not safe.feasible)
        self.saturated = command != unclamped
        self._pred_m = self.inverse.next_state(meas, meas_v, command)[0]
        self.last_command_m = command
        return command


    def _braked(self, command_m: float, pos_m: float, vel_mps: float) -> float:
        """
        Return command_m, or the nearest command after which the plant can still brake.

        The braking envelope (stroke_brake): the state after the tick must lie in a set from
        which a braking law stops the stage inside its stroke with |y''| <= a_max,f. A moved
        command must keep the tick within a_max,f too (ZohInverse's peak bound); if none of
        the envelope's intervals allows one, the braking law of the current state is applied
        (within a_max,f by construction). A state already outside the envelope (it can only
        start there) keeps its command and is counted.
        """
        brake, inverse = self.brake, self.inverse
        nxt_p, nxt_v = inverse.next_state(pos_m, vel_mps, command_m)
        if brake.admits(nxt_p, nxt_v):
            return command_m
        law = brake.law_of(pos_m, vel_mps)
        if law is None:
            self.brake_outside += 1
            return command_m
        self.brake_limited += 1
        a_max, lim = self.axis.a_max_mps2, self.command_limit_m
        best = brake.law_command(law, pos_m, vel_mps)
        for lo, hi in brake.intervals(pos_m, vel_mps):
            u = min(max(command_m, lo), hi)
            if abs(u - command_m) < abs(best - command_m) and abs(u) <= lim \
                    and inverse.peak_acceleration_mps2(pos_m, vel_mps, u) <= a_max:
                best = u
        return best


class DualFineController:
    """Both fine axes (X, Y), independent, same gains, each with its own plant parameters."""

    def __init__(self, plant: PlantConfig, cfg: FinePidConfig) -> None:
        self.axes = tuple(FineController(f, plant.timing.tf_s, cfg) for f in plant.fine)

    def reset(self) -> None:
        """Reset both axes."""
        for c in self.axes:
            c.reset()

    def plan_counts(self) -> dict[str, int]:
        """Return the arrival planners' counters summed over both axes (arrival_plan)."""
        return {'planned': sum(c.planner.planned for c in self.axes),
                'unplannable': sum(c.planner.unplannable for c in self.axes),
                'lp_solved': sum(c.planner.lp_solved for c in self.axes)}

    def step(self, target_m: Sequence[float], target_vel_mps: Sequence[float],
             target_acc_mps2: Sequence[float], measured_m: Sequence[float]) -> np.ndarray:
        """Return the commands (x, y) [m] for the coming tick."""
        return np.array([c.step(target_m[i], target_vel_mps[i], target_acc_mps2[i],
                                measured_m[i]) for i, c in enumerate(self.axes)])

    def step_exact(self, next_target_m: Sequence[float], measured_m: Sequence[float],
                   measured_vel_mps: Sequence[float],
                   arrival_targets_m: Optional[Sequence[Sequence[float]]] = None
                   ) -> np.ndarray:
        """
        Return the commands (x, y) [m] of FineController.step_exact for both axes.

        arrival_targets_m: per axis, the targets up to an arrival (FineController.step_exact).
        """
        ahead = arrival_targets_m if arrival_targets_m is not None else (None, None)
        return np.array([c.step_exact(next_target_m[i], measured_m[i], measured_vel_mps[i],
                                      ahead[i]) for i, c in enumerate(self.axes)])
