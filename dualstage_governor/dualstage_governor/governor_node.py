"""Governor node: publishes the fine reference, the coarse horizon and governor events."""

from __future__ import annotations

from collections import deque
from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args, PATTERN_FILE_HELP
from dualstage_common.horizon import EventKind, GovernorEvent as CoreEvent, GovernorStatus
from dualstage_common.pattern import load_pattern_csv
from dualstage_common.ros_convert import coarse_reference_msg, fine_reference_msgs
from dualstage_common.ros_convert import governor_event_msg, stamp_of
from dualstage_common.ros_support import declare_config, declare_plant, declare_run_scope
from dualstage_common.ros_support import no_qos_events, qos_for, spin_node
from dualstage_common.start_gate import listed_nodes, missing_start_nodes, required_subscribers
from dualstage_governor.config import GovernorConfig
from dualstage_governor.governor import Governor, pattern_reach_m
from dualstage_msgs.msg import CoarseReference, FineReference, GovernorEvent, StageState


class GovernorNode(Node):
    """
    ROS adapter of dualstage_governor.governor.Governor.

    At the start of coarse period k (the StageState of tick k Nf) it commits step k+1 (and
    step k at the very start) and publishes, per step m: the CoarseReference of m, the Nf
    FineReference samples of the period [m Ts, (m+1) Ts] (the fine node buffers them by
    tick), then the step's events. One period ahead, the MPC and the fine node never wait
    for the governor in realtime mode; the governor needs no measurement, so the order of its
    steps, and therefore every output, is the same as in the offline loop. The samples of the
    first period go out at once, later ones REFS_PER_TICK per state received (more when one
    is due within a period), so that the fine node gets them spread over the first half of
    the period before theirs rather than as a burst of Nf messages (in realtime, a burst
    held the 1 kHz loop for about 2 ms at every period start).

    Start: the state of tick 0 is answered only once governor.start_subscribers (the mpc on
    the coarse horizon, the fine node and the sim on the samples) are matched with the governor's
    publishers (dualstage_common.start_gate): the topics are volatile, and the sim seeing a
    node does not mean the governor does. Until then the state is not answered; the sim
    publishes it again (sim.resend_after_s).

    A state flagged with a fault (the sim's safe stop) halts it: it commits nothing more and
    publishes one HALTED event.
    """

    REFS_PER_TICK = 2

    def __init__(self, **kwargs) -> None:
        super().__init__('governor', **kwargs)
        plant = declare_plant(self)
        cfg = GovernorConfig.from_params(declare_config(self, GovernorConfig, 'governor.'),
                                         'governor node')
        pattern_file = self.declare_parameter('pattern_file', '').value
        if not pattern_file:
            raise ValueError('governor: parameter pattern_file is required')
        pattern = load_pattern_csv(pattern_file, reach_m=pattern_reach_m(plant, cfg))
        # whole-pattern planning (pattern_plan) runs here, before step 0; its progress lines
        # (only if it lasts over a second) and its summary go to the node's log
        self.governor = Governor(plant, cfg, pattern, progress=self.get_logger().info,
                                 always_summarize=True)
        self.nf = plant.timing.nf
        self.tf_ns = round(plant.timing.tf_s * 1e9)
        self.next_k = 0
        self.ignored = 0
        self.halted = False
        self.pending_refs: deque[FineReference] = deque()
        self.last_state: StageState | None = None
        self.run = declare_run_scope(self)
        self.ref_pub = self.run.publisher(
            self.create_publisher(FineReference, topics.REF, qos_for(topics.REF)))
        self.coarse_ref_pub = self.run.publisher(self.create_publisher(
            CoarseReference, topics.COARSE_REF, qos_for(topics.COARSE_REF)))
        self.events_pub = self.run.publisher(self.create_publisher(
            GovernorEvent, topics.EVENTS, qos_for(topics.EVENTS)))
        self.create_subscription(StageState, topics.STATE,
                                 self.run.accept(topics.STATE, self.on_state),
                                 qos_for(topics.STATE),
                                 event_callbacks=no_qos_events())
        consumers = listed_nodes(self.declare_parameter(
            'governor.start_subscribers', 'mpc,fine,sim', ParameterDescriptor(
                description='nodes whose /dualstage/coarse_ref or /dualstage/ref subscription '
                'must be matched before the governor answers the state of tick 0 (comma-'
                'separated; empty: answer at once, e.g. in one process)',
                read_only=True)).value)
        self.start_awaited = {topic: required_subscribers(topic, consumers)
                              for topic in (topics.COARSE_REF, topics.REF)}
        self.start_missing_logged = False
        self.get_logger().info(f'{len(pattern)} targets from {pattern_file}')
        if not self.governor.pattern.in_file_order:
            self.get_logger().info('visit order (file index of each target visited): ' + ' '.join(
                str(int(i)) for i in self.governor.pattern.file_index))

    def on_state(self, msg: StageState) -> None:
        """Commit and publish every coarse step up to the one this tick starts."""
        i = int(msg.step)
        self.last_state = msg
        if msg.fault != StageState.FAULT_NONE:
            self.halt(msg)
            return
        if i % self.nf != 0:
            self.publish_pending_refs(i)
            return
        k = i // self.nf + 1
        if self.next_k == 0 and not self.start_subscribers_matched():
            return      # the sim publishes state 0 again
        if k < self.next_k:
            self.ignored += 1
            self.publish_pending_refs(i)
            return
        while self.next_k <= k:
            cs = self.governor.step()
            stamp = stamp_of(cs.k * self.nf * self.tf_ns)
            self.coarse_ref_pub.publish(coarse_reference_msg(cs, stamp))
            self.pending_refs.extend(fine_reference_msgs(cs, self.nf, self.tf_ns))
            if cs.k == 0:  # tick 0 needs the whole first period
                self.publish_pending_refs(i + self.nf)
            for ev in cs.events:
                self.events_pub.publish(governor_event_msg(ev, stamp))
            if cs.status == GovernorStatus.STALLED:
                self.get_logger().error(f'governor stalled at step {cs.k}')
            self.next_k += 1
        self.publish_pending_refs(i)

    def start_subscribers_matched(self) -> bool:
        """Return True once governor.start_subscribers are matched with the publishers."""
        missing = []
        for topic, pub in ((topics.COARSE_REF, self.coarse_ref_pub), (topics.REF, self.ref_pub)):
            names = [f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                     for i in self.get_subscriptions_info_by_topic(topic)]
            missing += [f'{n} on {topic}' for n in missing_start_nodes(
                self.start_awaited[topic], names, pub.get_subscription_count())]
        if missing and not self.start_missing_logged:
            self.start_missing_logged = True
            self.get_logger().info('state 0 waits for ' + ', '.join(missing))
        return not missing

    def publish_pending_refs(self, i: int) -> None:
        """
        On the state of tick i, publish REFS_PER_TICK queued samples (oldest first) and any
        other due within one period (ticks <= i + Nf): a governor that fell behind catches up.
        """
        pending = self.pending_refs
        sent = 0
        while pending and (sent < self.REFS_PER_TICK or int(pending[0].step) <= i + self.nf):
            self.ref_pub.publish(pending.popleft())
            sent += 1

    def on_stop_signal(self, signal_name: str) -> None:
        """On SIGINT/SIGTERM: say in a HALTED event that the governor stops (the sim brakes)."""
        if self.last_state is not None and not self.governor.finished:
            self.halt(self.last_state, f'{signal_name}: the governor stops committing (the sim '
                      'brakes both stages to rest when the references stop)')

    def halt(self, msg: StageState, cause: str | None = None) -> None:
        """Stop committing once the sim reports a safe stop (or on a signal); say so once."""
        if self.halted:
            return
        self.halted = True
        if cause is None:
            cause = f'state {int(msg.step)} reports fault {int(msg.fault)}: no more commits'
        self.events_pub.publish(governor_event_msg(
            CoreEvent(EventKind.HALTED, int(msg.step) // self.nf, speed_scale=0.0, cause=cause),
            msg.header.stamp))
        self.get_logger().warning(cause)


def main(args: Sequence[str] | None = None) -> int:
    """Run the governor node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('governor', __doc__, required=(PATTERN_FILE_HELP,)), args)
    return spin_node(GovernorNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
