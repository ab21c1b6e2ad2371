"""Plant simulator node: owns /clock, integrates both stages, publishes the measured state."""

from __future__ import annotations

from array import array
import time
from typing import Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.horizon import EventKind, GovernorEvent as CoreEvent
from dualstage_common.pattern import load_pattern_csv
from dualstage_common.ros_convert import governor_event_msg, stamp_of
from dualstage_common.ros_support import declare_config, declare_plant, declare_run_scope
from dualstage_common.ros_support import qos_for, run_until_done
from dualstage_msgs.msg import CoarseCommand, CoarseReference, FineCommand, GovernorEvent
from dualstage_msgs.msg import StageState
from dualstage_sim.config import SimConfig
from dualstage_sim.plants import DualStagePlant
from dualstage_sim.safe_stop import AT_REST_M, AT_REST_MPS, CoarseBrake, Fault, fine_action_for
from dualstage_sim.safe_stop import FineAction, NeutralRamp
from dualstage_sim.tick_stats import process_cpu_s, tick_report, write_report

STEADY = ClockType.STEADY_TIME
# Realtime: least wall time between two ticks, in periods Tf, when catching up a late tick.
MIN_TICK_GAP = 0.75


class SimNode(Node):
    """
    ROS adapter of the plants (dualstage_sim.plants): one fine tick per step.

    Lockstep: state(i) is published, the tick advances once fine_cmd(i) and, at a coarse step,
    coarse_cmd(k) and the governor's coarse_ref(k) (its liveness) have arrived. Each state also carries the inputs the plants held over the
    tick before it, so a recording says what was applied in either mode; the state of the
    last tick is published too. Realtime: a steady wall-clock timer at Tf applies the latest
    commands (zero-order hold) and counts commands that missed their tick.

    Safety layer (dualstage_sim.safe_stop, README "What happens when"): a command stream or
    the governor silent beyond its watchdog (lockstep: a tick's command missing for
    sim.lockstep_timeout_s, or the period's coarse_ref not published; realtime: nothing on
    the stream for sim.watchdog_s) starts a safe stop: the sim brakes the coarse stage and
    holds, neutralises or keeps tracking the fine stage, flags every state with the fault,
    and ends the run once both stages rest (at most sim.safe_stop_time_s), publishing an
    ABORTED event with the cause; the node then exits 1. Lockstep re-publishes the state it
    waits on every sim.resend_after_s (a lost state is re-delivered).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('sim', **kwargs)
        self.plant_cfg = declare_plant(self)
        self.cfg = SimConfig.from_params(declare_config(self, SimConfig, 'sim.'), 'sim node')
        pattern_file = self.declare_parameter('pattern_file', '').value
        if not pattern_file:
            raise ValueError('sim: parameter pattern_file is required (the start is its first '
                             'target)')
        pattern = load_pattern_csv(pattern_file)
        timing = self.plant_cfg.timing
        self.nf = timing.nf
        self.tf_ns = round(timing.tf_s * 1e9)
        self.plants = DualStagePlant(self.plant_cfg, self.cfg.substeps)
        self.plants.reset(pattern.targets_m[0])
        self.torque_nm = (0.0, 0.0)
        self.fine_cmd_m = (0.0, 0.0)
        self.fine_cmds: dict[int, tuple[float, float]] = {}
        self.coarse_cmds: dict[int, tuple[float, float]] = {}
        self.misses_fine = 0
        self.misses_coarse = 0
        self.applied_k = -1
        self.applied_i = -1
        self.ignored = 0
        self.resent = 0
        self.last_ref_step = -1
        self.ticks_silent = {'coarse_cmd': 0, 'fine_cmd': 0, 'coarse_ref': 0}
        self.armed = False          # realtime watchdogs count from the first fine command
        self.fine_heard = False
        self.coarse_stale = False   # realtime: a coarse period passed without its command
        self.start_s = 0.0
        self.fault = Fault.NONE
        self.fault_cause = ''
        self.fault_tick = -1
        self.fine_action = FineAction.TRACK
        self.brakes = tuple(CoarseBrake(c, timing.tf_s) for c in self.plant_cfg.coarse)
        self.ramps: tuple[NeutralRamp, ...] = ()
        self.last_resend_s = 0.0
        self.started = False
        self.last_advance_s = 0.0
        self.done = False
        self.end_tick: int | None = None
        self.status = 'running'
        self.run = declare_run_scope(self)  # run id: publish with it, drop other runs'
        accept = self.run.accept
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, 10)
        self.state_pub = self.run.publisher(
            self.create_publisher(StageState, topics.STATE, qos_for(topics.STATE)))
        self.create_subscription(CoarseCommand, topics.COARSE_CMD,
                                 accept(topics.COARSE_CMD, self.on_coarse_cmd),
                                 qos_for(topics.COARSE_CMD))
        self.create_subscription(FineCommand, topics.FINE_CMD,
                                 accept(topics.FINE_CMD, self.on_fine_cmd),
                                 qos_for(topics.FINE_CMD))
        self.create_subscription(GovernorEvent, topics.EVENTS,
                                 accept(topics.EVENTS, self.on_event), qos_for(topics.EVENTS))
        self.create_subscription(CoarseReference, topics.COARSE_REF,
                                 accept(topics.COARSE_REF, self.on_coarse_ref),
                                 qos_for(topics.COARSE_REF))
        self.events_pub = self.run.publisher(self.create_publisher(
            GovernorEvent, topics.EVENTS, qos_for(topics.EVENTS)))
        self.steady = Clock(clock_type=STEADY)
        self.created_s: float | None = None
        self.start_timer = self.create_timer(0.02, self.try_start, clock=self.steady)
        self.overruns = 0
        # realtime timing record: wall time of each tick, state-to-fine-command round trips
        self.tick_log_file = self.declare_parameter('tick_log_file', '').value
        self.tick_times_s = array('d')
        self.fine_round_trip_s = array('d')
        self.fine_miss_ticks = array('q')
        self.cpu_at_start_s = 0.0

    # -- start and end ---------------------------------------------------------------------
    def try_start(self) -> None:
        """
        Publish tick 0 once the governor, MPC and fine node listen to the state.

        A node that never comes (or died before the start) ends the run after
        sim.start_timeout_s, naming how many listeners there are: nothing has moved.
        """
        count = self.state_pub.get_subscription_count()
        if count < self.cfg.start_subscribers:
            if self.created_s is None:
                self.created_s = time.perf_counter()
            elif time.perf_counter() - self.created_s > self.cfg.start_timeout_s:
                self.start_timer.cancel()
                self.status = (f'aborted: {count} of {self.cfg.start_subscribers} subscribers '
                               f'on {topics.STATE} after sim.start_timeout_s = '
                               f'{self.cfg.start_timeout_s} s; nothing moved')
                self.done = True
                self.get_logger().error(f'run {self.status} at tick 0')
            return
        self.start_timer.cancel()
        self.started = True
        self.cpu_at_start_s = process_cpu_s()
        self.last_advance_s = self.last_resend_s = self.start_s = time.perf_counter()
        self.get_logger().info(f'starting in {self.cfg.mode} mode')
        self.publish_state()

    def on_event(self, msg: GovernorEvent) -> None:
        """End the run sim.settle_time_s after FINISHED, after the current step on STALLED."""
        if self.end_tick is not None or self.fault != Fault.NONE:
            return
        ts = self.plant_cfg.timing.ts_s
        if msg.kind == GovernorEvent.KIND_FINISHED:
            self.end_tick = (int(msg.step) + self.cfg.settle_steps(ts) + 1) * self.nf
            self.status = 'finished'
        elif msg.kind == GovernorEvent.KIND_STALLED:
            self.end_tick = (int(msg.step) + 1) * self.nf
            self.status = 'stalled'

    def check_end(self) -> bool:
        """Return True (and stop) once the end tick or the run time limit is reached."""
        limit = self.cfg.max_steps(self.plant_cfg.timing.ts_s) * self.nf
        if self.end_tick is None and self.plants.tick >= limit:
            self.end_tick, self.status = self.plants.tick, 'timeout'
        if self.end_tick is not None and self.plants.tick >= self.end_tick:
            if not self.done:
                self.done = True
                self.get_logger().info(
                    f'run {self.status} at tick {self.plants.tick}; deadline misses fine '
                    f'{self.misses_fine}, coarse {self.misses_coarse}; overruns '
                    f'{self.overruns}; ignored {self.ignored}; resent {self.resent}')
                self.write_tick_log()
            return True
        return False

    # -- commands ----------------------------------------------------------------------------
    def on_coarse_cmd(self, msg: CoarseCommand) -> None:
        """Store the torque of coarse step msg.step; duplicate or stale steps are ignored."""
        k = int(msg.step)
        self.ticks_silent['coarse_cmd'] = 0
        stale = k <= self.applied_k if self.cfg.mode == 'realtime' \
            else k * self.nf < self.plants.tick
        if stale or k in self.coarse_cmds:
            self.ignored += 1
            return
        self.coarse_cmds[k] = (msg.torque_x_nm, msg.torque_y_nm)
        self.try_advance()

    def on_fine_cmd(self, msg: FineCommand) -> None:
        """Store the fine input of tick msg.step; duplicate or stale ticks are ignored."""
        i = int(msg.step)
        self.ticks_silent['fine_cmd'] = 0
        self.fine_heard = True
        stale = i <= self.applied_i if self.cfg.mode == 'realtime' else i < self.plants.tick
        if stale or i in self.fine_cmds:
            self.ignored += 1
            return
        self.fine_cmds[i] = (msg.u_x_m, msg.u_y_m)
        if 0 < i <= len(self.tick_times_s):  # state i came from the tick taken at [i - 1]
            self.fine_round_trip_s.append(time.perf_counter() - self.tick_times_s[i - 1])
        self.try_advance()

    def on_coarse_ref(self, msg: CoarseReference) -> None:
        """Note the governor's progress: the newest coarse step it published."""
        self.ticks_silent['coarse_ref'] = 0
        self.last_ref_step = max(self.last_ref_step, int(msg.step))

    # -- stepping ----------------------------------------------------------------------------
    def try_advance(self) -> None:
        """Lockstep: advance while the commands of the current tick are there."""
        if self.cfg.mode != 'lockstep' or not self.started or self.paced:
            return
        while not self.done:
            i = self.plants.tick
            k, j = divmod(i, self.nf)
            if j == 0 and k >= 1 and self.fault == Fault.NONE and self.last_ref_step < k:
                return      # the governor's step k is not out yet (it is one period ahead)
            if i not in self.fine_cmds:
                return
            if self.fault != Fault.NONE:
                self.fine_cmd_m = self.fine_cmds.pop(i)
                self.advance_safe_stop()
                continue
            if j == 0:
                if k not in self.coarse_cmds:
                    return
                self.torque_nm = self.coarse_cmds.pop(k)
            self.fine_cmd_m = self.fine_cmds.pop(i)
            self.plants.advance(self.torque_nm, self.fine_cmd_m)
            self.last_advance_s = time.perf_counter()
            self.publish_state()
            if self.check_end():
                return

    def on_tick(self) -> None:
        """
        Realtime: apply the latest commands (zero-order hold), count misses, advance one tick.

        The fine command of state i is due at the next tick (one Tf); the coarse command of
        step k by the end of its period (Ts). A late command still replaces an older one when
        it arrives (it is the latest); the tick it missed is counted. A coarse period that
        ends without its command is followed by braking (dualstage_sim.safe_stop.CoarseBrake)
        until a newer command comes: a torque is never held for more than two periods.
        """
        if self.done:
            return
        self.tick_times_s.append(time.perf_counter())
        if self.fault != Fault.NONE:
            self.advance_safe_stop()
            return
        if self.check_watchdog():
            return
        i = self.plants.tick
        k, j = divmod(i, self.nf)
        if self.coarse_cmds:
            newest = max(self.coarse_cmds)
            self.torque_nm = self.coarse_cmds[newest]
            self.applied_k = newest
            self.coarse_cmds.clear()
            self.coarse_stale = False
        if j == 0 and k > 0 and self.applied_k < k - 1:
            # the torque of step k-1 never came: the one held is two periods old; brake
            # until a newer command comes (a stale torque is held for at most one period)
            self.misses_coarse += 1
            self.coarse_stale = True
        if self.coarse_stale:
            self.torque_nm = self.brake_torques_nm()
        if i not in self.fine_cmds:
            self.misses_fine += 1
            self.fine_miss_ticks.append(i)
        if self.fine_cmds:
            newest = max(self.fine_cmds)
            self.fine_cmd_m = self.fine_cmds[newest]
            self.applied_i = newest
            self.fine_cmds.clear()
        self.plants.advance(self.torque_nm, self.fine_cmd_m)
        self.publish_state()
        self.check_end()

    def check_watchdog(self) -> bool:
        """
        Realtime: start a safe stop if a stream was silent for sim.watchdog_s; say if so.

        Silence is counted in ticks run since the stream's last message, not in wall time,
        so that a sim that was itself descheduled does not blame the others.
        """
        if not self.armed:
            # the loop is closed once the first fine command came (it needs the governor's
            # refs); before that only the start itself is watched
            if self.fine_heard:
                self.armed = True
                self.ticks_silent = dict.fromkeys(self.ticks_silent, 0)
            elif time.perf_counter() - self.start_s > self.cfg.lockstep_timeout_s:
                self.enter_safe_stop(Fault.FINE_CMD, 'no fine_cmd within sim.lockstep_timeout_s '
                                     f'= {self.cfg.lockstep_timeout_s} s of the start')
                return True
            else:
                return False
        tf = self.plant_cfg.timing.tf_s
        for stream, fault, who, limit_s, key in (
                ('coarse_cmd', Fault.COARSE_CMD, 'mpc', self.cfg.watchdog_s, 'watchdog_s'),
                ('fine_cmd', Fault.FINE_CMD, 'fine', self.cfg.watchdog_s, 'watchdog_s'),
                ('coarse_ref', Fault.GOVERNOR, 'governor', self.cfg.governor_watchdog_s,
                 'governor_watchdog_s')):
            self.ticks_silent[stream] += 1
            if self.ticks_silent[stream] > limit_s / tf:
                self.enter_safe_stop(fault, f'no {stream} for {self.ticks_silent[stream]} ticks '
                                     f'(> sim.{key} = {limit_s} s; {who} silent)')
                return True
        return False

    def check_lockstep_timeout(self) -> None:
        """
        Lockstep: re-publish the awaited state, or stop safely once an input is overdue.

        Simulated time stands still while the sim waits. Every sim.resend_after_s the state
        of the tick is published again (a lost state is re-delivered; the nodes answer a
        duplicate with their command again). After sim.lockstep_timeout_s the missing stream
        is declared silent: at a period start the governor's coarse_ref, then the coarse
        command (the fine node waits for it there), else the fine command.
        """
        if not self.started or self.done or self.cfg.mode != 'lockstep' or self.paced:
            return
        now = time.perf_counter()
        waited_s = now - self.last_advance_s
        i = self.plants.tick
        if waited_s >= self.cfg.lockstep_timeout_s:
            k, j = divmod(i, self.nf)
            if j == 0 and k >= 1 and self.last_ref_step < k and self.fault == Fault.NONE:
                self.enter_safe_stop(Fault.GOVERNOR, f'no coarse_ref for step {k} within '
                                     f'{self.cfg.lockstep_timeout_s} s (governor silent)')
                self.try_advance()
            elif j == 0 and k not in self.coarse_cmds and self.fault == Fault.NONE:
                self.enter_safe_stop(Fault.COARSE_CMD, f'no coarse_cmd for step {k} within '
                                     f'{self.cfg.lockstep_timeout_s} s (mpc silent)')
            elif i not in self.fine_cmds:
                self.enter_safe_stop(Fault.FINE_CMD, f'no fine_cmd for tick {i} within '
                                     f'{self.cfg.lockstep_timeout_s} s (fine silent)')
            return
        if now - self.last_resend_s >= self.cfg.resend_after_s and \
                waited_s >= self.cfg.resend_after_s:
            self.last_resend_s = now
            self.resent += 1
            self.publish_state()

    # -- safe stop ---------------------------------------------------------------------------
    @property
    def paced(self) -> bool:
        """Return True if ticks follow the wall clock (realtime, or a safe stop without fine)."""
        return self.cfg.mode == 'realtime' or (
            self.fault != Fault.NONE and self.fine_action != FineAction.TRACK)

    def enter_safe_stop(self, fault: Fault, cause: str) -> None:
        """
        Take over the plants (dualstage_sim.safe_stop) for the fault, or escalate.

        A second fault during a safe stop only matters if the fine stage was still tracking
        (the governor was silent and then the fine node too): the fine stage goes neutral.
        """
        if self.fault != Fault.NONE:
            if fault == Fault.FINE_CMD and self.fine_action == FineAction.TRACK:
                self.fault_cause += f'; then {cause}'
                self._start_fine_action(FineAction.NEUTRAL)
            return
        self.fault, self.fault_cause, self.fault_tick = fault, cause, self.plants.tick
        self.last_advance_s = time.perf_counter()    # the watchdog starts again
        self._start_fine_action(fine_action_for(fault))
        self.coarse_cmds.clear()
        self.get_logger().error(
            f'fault at t = {self.plants.time_s:.3f} s (tick {self.plants.tick}): {cause}; '
            f'safe stop: coarse braking, fine {self.fine_action.value}')

    def _start_fine_action(self, action: FineAction) -> None:
        self.fine_action = action
        if action == FineAction.NEUTRAL:
            self.ramps = tuple(NeutralRamp(f, self.plant_cfg.timing.tf_s, u)
                               for f, u in zip(self.plant_cfg.fine, self.fine_cmd_m))

    def brake_torques_nm(self) -> tuple[float, float]:
        """Return the braking torques (x, y) [N m] for the coarse state now (CoarseBrake)."""
        return tuple(b.torque_nm(c.pos_m, c.vel_mps)
                     for b, c in zip(self.brakes, self.plants.coarse))

    def advance_safe_stop(self) -> None:
        """Advance one tick under the safe-stop inputs; end the run once both stages rest."""
        p = self.plants
        self.torque_nm = self.brake_torques_nm()
        if self.fine_action == FineAction.NEUTRAL:
            self.fine_cmd_m = tuple(r.next_m() for r in self.ramps)
        elif self.fine_action == FineAction.TRACK and self.cfg.mode == 'realtime' and \
                self.fine_cmds:
            self.fine_cmd_m = self.fine_cmds[max(self.fine_cmds)]
        self.fine_cmds.clear()
        self.coarse_cmds.clear()
        p.advance(self.torque_nm, self.fine_cmd_m)
        self.last_advance_s = time.perf_counter()
        self.publish_state()
        resting = all(abs(c.vel_mps) <= AT_REST_MPS for c in p.coarse) and all(
            abs(f.vel_mps) <= AT_REST_MPS and abs(f.pos_m - u) <= AT_REST_M
            for f, u in zip(p.fine, self.fine_cmd_m)) and all(r.done for r in self.ramps)
        elapsed_s = (p.tick - self.fault_tick) * p.tf_s
        if resting or elapsed_s >= self.cfg.safe_stop_time_s:
            how = (f'both stages at rest after {elapsed_s:.3f} s' if resting else
                   f'not at rest after sim.safe_stop_time_s = {self.cfg.safe_stop_time_s} s')
            self.status = (f'safe stop: {self.fault_cause}; coarse braked, fine '
                           f'{self.fine_action.value}; {how}')
            self.end_tick = p.tick
            self.events_pub.publish(governor_event_msg(
                CoreEvent(EventKind.ABORTED, p.tick // self.nf, speed_scale=0.0,
                          cause=self.status), stamp_of(p.tick * self.tf_ns)))
            self.check_end()

    def write_tick_log(self) -> None:
        """Realtime: write the timing report (dualstage_sim.tick_stats) to tick_log_file."""
        if not self.tick_log_file or self.cfg.mode != 'realtime':
            return
        report = tick_report(
            self.tick_times_s, self.plant_cfg.timing.tf_s, self.nf,
            misses_fine=self.misses_fine, misses_coarse=self.misses_coarse,
            overruns=self.overruns, fine_round_trip_s=self.fine_round_trip_s,
            fine_miss_ticks=self.fine_miss_ticks,
            extra={'status': self.status, 'ignored': self.ignored,
                   'cpu_run_s': process_cpu_s() - self.cpu_at_start_s})
        write_report(self.tick_log_file, report)

    @property
    def exit_code(self) -> int:
        """Return 0 for a finished run, 1 otherwise (stalled, timed out, safe stop)."""
        return 0 if self.status == 'finished' else 1

    def spin(self, executor, should_stop=lambda: False) -> None:
        """
        Run the node in executor until the run ends.

        Realtime ticks (and safe-stop ticks that need no command) are paced here, not by an
        rclpy timer: an overdue timer is served before subscriptions, so a loop that falls
        behind would starve the very commands it waits for. Between two ticks every ready
        callback runs; a tick that starts more than one period late is counted as an overrun
        and the schedule restarts from now. The first realtime tick waits until the commands
        of state 0 are there (at most sim.lockstep_timeout_s): the run starts with the loop
        closed, not with the controllers' first-call warm-up. A late tick is caught up, but
        the next one comes no sooner than MIN_TICK_GAP periods after it, so that the fine
        node keeps most of its period.
        """
        tf_s = self.plant_cfg.timing.tf_s
        next_s = None
        while not self.done and not should_stop():
            if not self.paced or not self.started:
                executor.spin_once(timeout_sec=0.05)
                self.check_lockstep_timeout()
                continue
            now = time.perf_counter()
            if next_s is None:
                if self.cfg.mode == 'realtime' and self.plants.tick == 0 and \
                        not self._first_commands_in(now):
                    executor.spin_once(timeout_sec=0.01)
                    continue
                next_s = now + tf_s
            if now < next_s:
                executor.spin_once(timeout_sec=next_s - now)
                continue
            self.on_tick()
            next_s += tf_s
            if now - next_s > tf_s:
                self.overruns += 1
                next_s = now + tf_s
            next_s = max(next_s, now + MIN_TICK_GAP * tf_s)

    def _first_commands_in(self, now_s: float) -> bool:
        """Realtime start: True once fine and coarse commands of state 0 are there (or late)."""
        return (0 in self.fine_cmds and 0 in self.coarse_cmds) or \
            now_s - self.last_advance_s >= self.cfg.lockstep_timeout_s

    def publish_state(self) -> None:
        """Publish /clock and the measured state of the current tick."""
        p = self.plants
        i = p.tick
        stamp = stamp_of(i * self.tf_ns)
        if i % self.cfg.clock_period_ticks == 0:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        cx, cy = p.coarse
        fx, fy = p.fine
        msg = StageState()
        msg.header.stamp = stamp
        msg.step = i
        msg.coarse_pos_x_m, msg.coarse_pos_y_m = cx.pos_m, cy.pos_m
        msg.coarse_vel_x_mps, msg.coarse_vel_y_mps = cx.vel_mps, cy.vel_mps
        msg.fine_pos_x_m, msg.fine_pos_y_m = fx.pos_m, fy.pos_m
        msg.fine_vel_x_mps, msg.fine_vel_y_mps = fx.vel_mps, fy.vel_mps
        msg.beam_x_m, msg.beam_y_m = cx.pos_m + fx.pos_m, cy.pos_m + fy.pos_m
        msg.applied_torque_x_nm, msg.applied_torque_y_nm = self.torque_nm
        msg.applied_fine_u_x_m, msg.applied_fine_u_y_m = self.fine_cmd_m
        msg.deadline_misses_fine = self.misses_fine
        msg.deadline_misses_coarse = self.misses_coarse
        msg.fault = int(self.fault)
        self.state_pub.publish(msg)


def main(args: Sequence[str] | None = None) -> int:
    """Run the sim node until the run ends; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('sim', __doc__), args)
    return run_until_done(SimNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
