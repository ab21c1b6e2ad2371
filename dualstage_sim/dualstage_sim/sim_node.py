"""Plant simulator node: owns /clock, integrates both stages, publishes the measured state."""

from __future__ import annotations

import time
from typing import Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args, PATTERN_FILE_HELP
from dualstage_common.horizon import GovernorEvent as CoreEvent
from dualstage_common.pattern import load_pattern_csv
from dualstage_common.ros_convert import governor_event_msg, stamp_of
from dualstage_common.ros_support import declare_config, declare_plant, declare_run_scope
from dualstage_common.ros_support import qos_for, run_until_done
from dualstage_common.start_gate import missing_start_nodes
from dualstage_msgs.msg import CoarseCommand, CoarseReference, FineCommand, GovernorEvent
from dualstage_msgs.msg import StageState
from dualstage_sim.config import SimConfig
from dualstage_sim.supervisor import SimSupervisor
from dualstage_sim.tick_stats import process_cpu_s, tick_report, write_report

STEADY = ClockType.STEADY_TIME
START_GATE_PERIOD_S = 0.02    # wall time between two looks at the state's subscribers


def _supervised(name: str, doc: str) -> property:
    """Return a read-only property that reads the supervisor's attribute `name`."""
    return property(lambda self: getattr(self.supervisor, name), doc=doc)


class SimNode(Node):
    """
    ROS adapter of the sim's supervisor (dualstage_sim.supervisor) and its plants.

    The supervisor decides everything (start gate timeout, lockstep gate, re-sends, realtime
    pacing, watchdogs, safe stop, how the run ended) from the commands and the steady-clock
    time this node hands it; the node declares the parameters, converts the messages,
    publishes the state, /clock and the ABORTED event, writes the realtime timing report,
    and runs the spin loop (`spin`). Each state carries the inputs the plants held over the
    tick before it, so a recording says what was applied in either mode.

    Start gate: tick 0 is published once the first sim.start_subscribers nodes named in
    sim.start_nodes subscribe to /dualstage/state (by node name, from the ROS graph) and the
    state publisher is matched with them; any other subscriber never counts. The process
    exit status is the supervisor's RunEnd (dualstage_common.run_outcome).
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
        self.tf_ns = round(self.plant_cfg.timing.tf_s * 1e9)
        self.supervisor = SimSupervisor(self.plant_cfg, self.cfg, pattern.targets_m[0], self)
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
        self.start_timer = self.create_timer(START_GATE_PERIOD_S, self.try_start,
                                             clock=self.steady)
        # realtime timing record (the supervisor keeps the tick times and round trips)
        self.tick_log_file = self.declare_parameter('tick_log_file', '').value
        self.cpu_at_start_s = 0.0

    plants = _supervised('plants', 'The plants (dualstage_sim.plants.DualStagePlant).')
    status = _supervised('status', 'How the run goes or ended, as text.')
    run_end = _supervised('run_end', 'How the run ended (RunEnd), None while it runs.')
    started = _supervised('started', 'True once tick 0 was published.')
    done = _supervised('done', 'True once the run ended.')
    fault = _supervised('fault', 'The safe stop\'s fault (Fault.NONE: none).')
    fault_tick = _supervised('fault_tick', 'The tick the safe stop began at (-1: none).')
    fine_action = _supervised('fine_action', 'What the fine stage does in a safe stop.')
    ignored = _supervised('ignored', 'Duplicate or stale commands ignored.')
    resent = _supervised('resent', 'Lockstep: states published again.')
    misses_fine = _supervised('misses_fine', 'Realtime: fine deadline misses.')
    misses_coarse = _supervised('misses_coarse', 'Realtime: coarse deadline misses.')
    overruns = _supervised('overruns', 'Realtime: ticks more than one period late.')

    # -- start gate and end --------------------------------------------------------------------
    def start_gate_missing(self) -> list[str]:
        """Return the start nodes not yet subscribed to (and matched with) the state."""
        infos = self.get_subscriptions_info_by_topic(topics.STATE)
        names = [f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos]
        return missing_start_nodes(self.cfg.start_node_names, names,
                                   self.state_pub.get_subscription_count())

    def try_start(self) -> None:
        """Start timer: hand the start gate's answer to the supervisor until it decides."""
        if self.supervisor.try_start(self.start_gate_missing(), time.perf_counter()):
            self.start_timer.cancel()
            if self.supervisor.started:
                self.cpu_at_start_s = process_cpu_s()

    def on_event(self, msg: GovernorEvent) -> None:
        """Hand FINISHED and STALLED to the supervisor (it ends the run on them)."""
        self.supervisor.on_event(int(msg.kind), int(msg.step))

    @property
    def exit_code(self) -> int:
        """Return the process exit status: the RunEnd of the run (0 only for FINISHED)."""
        return self.supervisor.exit_status

    # -- commands ----------------------------------------------------------------------------
    def on_coarse_cmd(self, msg: CoarseCommand) -> None:
        """Hand the torque of coarse step msg.step to the supervisor."""
        self.supervisor.on_coarse_cmd(int(msg.step), (msg.torque_x_nm, msg.torque_y_nm),
                                      time.perf_counter())

    def on_fine_cmd(self, msg: FineCommand) -> None:
        """Hand the fine input of tick msg.step to the supervisor."""
        self.supervisor.on_fine_cmd(int(msg.step), (msg.u_x_m, msg.u_y_m), time.perf_counter())

    def on_coarse_ref(self, msg: CoarseReference) -> None:
        """Note the governor's progress: the newest coarse step it published."""
        self.supervisor.on_coarse_ref(int(msg.step), time.perf_counter())

    # -- the loop ----------------------------------------------------------------------------
    def spin(self, executor, should_stop=lambda: False) -> None:
        """
        Run the node in executor until the run ends (SimSupervisor.poll paces the ticks).

        Between two polls every ready callback runs; unpaced waits are followed by the
        lockstep timeout check (re-send, or a safe stop once an input is overdue).
        """
        sup = self.supervisor
        while not sup.done and not should_stop():
            wait_s = sup.poll(time.perf_counter())
            if wait_s is None:
                continue
            executor.spin_once(timeout_sec=wait_s)
            sup.check_lockstep_timeout(time.perf_counter())

    # -- SupervisorOutput --------------------------------------------------------------------
    def publish_state(self) -> None:
        """Publish /clock and the measured state of the current tick."""
        sup = self.supervisor
        p = sup.plants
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
        msg.applied_torque_x_nm, msg.applied_torque_y_nm = sup.torque_nm
        msg.applied_fine_u_x_m, msg.applied_fine_u_y_m = sup.fine_cmd_m
        msg.deadline_misses_fine = sup.misses_fine
        msg.deadline_misses_coarse = sup.misses_coarse
        msg.fault = int(sup.fault)
        self.state_pub.publish(msg)

    def publish_event(self, event: CoreEvent, tick: int) -> None:
        """Publish an event (the supervisor's ABORTED) stamped with the sim time of tick."""
        self.events_pub.publish(governor_event_msg(event, stamp_of(tick * self.tf_ns)))

    def log_info(self, text: str) -> None:
        """Log a line at info level."""
        self.get_logger().info(text)

    def log_error(self, text: str) -> None:
        """Log a line at error level."""
        self.get_logger().error(text)

    def run_ended(self) -> None:
        """Write the realtime timing report once the run is over."""
        self.write_tick_log()

    def write_tick_log(self) -> None:
        """Realtime: write the timing report (dualstage_sim.tick_stats) to tick_log_file."""
        if not self.tick_log_file or self.cfg.mode != 'realtime' or not self.started:
            return
        sup = self.supervisor
        report = tick_report(
            sup.tick_times_s, self.plant_cfg.timing.tf_s, self.plant_cfg.timing.nf,
            misses_fine=sup.misses_fine, misses_coarse=sup.misses_coarse,
            overruns=sup.overruns, fine_round_trip_s=sup.fine_round_trip_s,
            fine_miss_ticks=sup.fine_miss_ticks,
            extra={'status': sup.status, 'ignored': sup.ignored,
                   'cpu_run_s': process_cpu_s() - self.cpu_at_start_s})
        write_report(self.tick_log_file, report)


def main(args: Sequence[str] | None = None) -> int:
    """Run the sim node until the run ends; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('sim', __doc__, required=(PATTERN_FILE_HELP,)), args)
    return run_until_done(SimNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
