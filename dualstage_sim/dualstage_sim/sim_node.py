"""Plant simulator node: owns /clock, integrates both stages, publishes state and arrivals."""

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
from dualstage_common.ros_support import no_qos_events, qos_for, run_until_done
from dualstage_common.start_gate import missing_start_nodes, required_subscribers
from dualstage_fine.config import FinePidConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.profile import ref_limits
from dualstage_governor.visit_order import apply_visit_order
from dualstage_mpc.config import MpcConfig
from dualstage_msgs.msg import CoarseCommand, CoarseReference, FineCommand, FineReference
from dualstage_msgs.msg import GovernorEvent, StageState, TargetArrival
from dualstage_sim.arrivals import ArrivalDetector, arrival_band_m, ArrivalStream
from dualstage_sim.arrivals import TargetArrival as CoreArrival
from dualstage_sim.config import SimConfig
from dualstage_sim.preflight import predict, Preflight, PreflightRefusal
from dualstage_sim.ros_convert import target_arrival_msg
from dualstage_sim.scenario import Scenario
from dualstage_sim.supervisor import SimSupervisor
from dualstage_sim.tick_stats import process_cpu_s, tick_report, write_report

STEADY = ClockType.STEADY_TIME
START_GATE_PERIOD_S = 0.02    # wall time between two looks at the state's subscribers
# The sim reads /dualstage/ref only to find the arrivals, outside the control loop: a reader
# queue of 10 s of samples absorbs a loaded realtime loop that takes callbacks late (200, the
# topic's depth, overflowed with both cores busy); a sample still lost is handled by
# ArrivalStream (its tick counts as outside every band).
REF_QUEUE_DEPTH = 10_000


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
    state publisher is matched with them; any other subscriber never counts. Those of them
    that subscribe to /dualstage/arrivals (start_gate.SUBSCRIBER_NODES: the recorder) must be
    matched with the arrivals publisher too, since target 0 arrives at tick 0 and the topic
    is volatile. The process exit status is the supervisor's RunEnd
    (dualstage_common.run_outcome).

    Preflight (sim.preflight, dualstage_sim.preflight): the constructor predicts the run
    offline with the same cores and every node's parameters, and refuses the pattern (exit 2,
    each missed target by row) before the start gate if the predicted run fails.

    Arrivals: one TargetArrival per target on /dualstage/arrivals, as it happens
    (dualstage_sim.arrivals.ArrivalStream over the ref samples of /dualstage/ref and the
    beam of each published tick; the rest at the end of the run), stamped with the sim time
    of the planned tick, target_index the pattern file's row. The targets come in the
    governor's visit order (governor.* parameters, apply_visit_order: deterministic, so the
    same order as the governor's), the band from the governor's ref acceleration limit.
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
        governor_cfg = GovernorConfig.from_params(
            declare_config(self, GovernorConfig, 'governor.'), 'sim node')
        self.preflight = self._preflight(pattern_file, pattern, governor_cfg)
        self.arrivals = self._arrival_stream(pattern, governor_cfg)
        self.supervisor = SimSupervisor(self.plant_cfg, self.cfg, pattern.targets_m[0], self)
        self.run = declare_run_scope(self)  # run id: publish with it, drop other runs'
        accept = self.run.accept
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, 10)
        self.state_pub = self.run.publisher(
            self.create_publisher(StageState, topics.STATE, qos_for(topics.STATE)))
        self.create_subscription(CoarseCommand, topics.COARSE_CMD,
                                 accept(topics.COARSE_CMD, self.on_coarse_cmd),
                                 qos_for(topics.COARSE_CMD),
                                 event_callbacks=no_qos_events())
        self.create_subscription(FineCommand, topics.FINE_CMD,
                                 accept(topics.FINE_CMD, self.on_fine_cmd),
                                 qos_for(topics.FINE_CMD),
                                 event_callbacks=no_qos_events())
        self.create_subscription(GovernorEvent, topics.EVENTS,
                                 accept(topics.EVENTS, self.on_event), qos_for(topics.EVENTS),
                                 event_callbacks=no_qos_events())
        self.create_subscription(CoarseReference, topics.COARSE_REF,
                                 accept(topics.COARSE_REF, self.on_coarse_ref),
                                 qos_for(topics.COARSE_REF),
                                 event_callbacks=no_qos_events())
        self.events_pub = self.run.publisher(self.create_publisher(
            GovernorEvent, topics.EVENTS, qos_for(topics.EVENTS)))
        ref_qos = qos_for(topics.REF)
        ref_qos.depth = max(ref_qos.depth, REF_QUEUE_DEPTH)
        self.create_subscription(FineReference, topics.REF, accept(topics.REF, self.on_ref),
                                 ref_qos,
                                 event_callbacks=no_qos_events())
        self.arrivals_pub = self.run.publisher(self.create_publisher(
            TargetArrival, topics.ARRIVALS, qos_for(topics.ARRIVALS)))
        self.steady = Clock(clock_type=STEADY)
        self.start_timer = self.create_timer(START_GATE_PERIOD_S, self.try_start,
                                             clock=self.steady)
        # realtime timing record (the supervisor keeps the tick times and round trips)
        self.tick_log_file = self.declare_parameter('tick_log_file', '').value
        self.cpu_at_start_s = 0.0

    def _preflight(self, pattern_file: str, pattern,
                   governor_cfg: GovernorConfig) -> Preflight | None:
        """
        Predict the run offline (dualstage_sim.preflight) unless sim.preflight is false.

        Raises PreflightRefusal (exit 2 before tick 0) if the predicted run fails. The
        prediction needs every node's parameters: the sim then declares the mpc's and the
        fine node's too (one params file for the graph, as bringup passes it).
        """
        if not self.cfg.preflight:
            return None
        mpc_cfg = MpcConfig.from_params(declare_config(self, MpcConfig, 'mpc.'), 'sim node')
        fine_cfg = FinePidConfig.from_params(declare_config(self, FinePidConfig, 'fine_pid.'),
                                             'sim node')
        scenario = Scenario(self.plant_cfg, governor_cfg, mpc_cfg, fine_cfg, self.cfg,
                            source='sim node')
        self.log_info(f'preflight: predicting the run of {pattern_file} offline')
        result = predict(scenario, pattern, progress=lambda line: self.log_info(
            f'preflight: {line}'))
        if not result.accepted:
            raise PreflightRefusal(result.refusal(pattern_file))
        self.log_info(result.summary())
        return result

    def _arrival_stream(self, pattern, gov: GovernorConfig) -> ArrivalStream:
        """Return the ArrivalStream of the pattern in the governor's visit order."""
        ordered = apply_visit_order(pattern, self.plant_cfg, gov)
        _, a_ref_mps2 = ref_limits(self.plant_cfg, gov.ref_accel_share)   # bounds |ref''|
        band_m = arrival_band_m(float(max(a_ref_mps2)), self.plant_cfg.timing.tf_s)
        return ArrivalStream(ArrivalDetector(ordered.targets_m, band_m, self.cfg.target_tol_m,
                                             ordered.file_index))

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
        """
        Return the start nodes not yet subscribed to (and matched with) the state.

        Those of them that subscribe to the arrivals (start_gate.SUBSCRIBER_NODES: the
        recorder) must be matched with the arrivals publisher too: target 0 arrives at tick 0
        and the topic is volatile. Once on the state, such a node is named '<node> on
        /dualstage/arrivals' until then.
        """
        missing = missing_start_nodes(self.cfg.start_node_names,
                                      self._subscriber_names(topics.STATE),
                                      self.state_pub.get_subscription_count())
        missing += [f'{n} on {topics.ARRIVALS}' for n in missing_start_nodes(
            required_subscribers(topics.ARRIVALS, self.cfg.start_node_names),
            self._subscriber_names(topics.ARRIVALS),
            self.arrivals_pub.get_subscription_count()) if n not in missing]
        return missing

    def _subscriber_names(self, topic: str) -> list[str]:
        """Return the fully qualified names of the nodes that subscribe to topic."""
        return [f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                for i in self.get_subscriptions_info_by_topic(topic)]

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

    def on_ref(self, msg: FineReference) -> None:
        """Hand the ref position of tick msg.step to the arrival stream; publish arrivals."""
        self.publish_arrivals(self.arrivals.on_ref(int(msg.step), msg.position_m))

    def publish_arrivals(self, arrivals: Sequence[CoreArrival]) -> None:
        """Publish each arrival on /dualstage/arrivals, stamped with its tick's sim time."""
        for a in arrivals:
            self.arrivals_pub.publish(target_arrival_msg(a, stamp_of(a.tick * self.tf_ns)))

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
        self.publish_arrivals(self.arrivals.on_beam(i, (msg.beam_x_m, msg.beam_y_m)))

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
        """Publish the arrivals still open and write the realtime timing report."""
        self.publish_arrivals(self.arrivals.finish())
        if self.arrivals.lost_refs:
            self.get_logger().warning(
                f'arrivals: {self.arrivals.lost_refs} ref samples never reached the sim; '
                'their ticks counted as outside every target band')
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
