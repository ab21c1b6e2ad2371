"""Governor node: publishes the fine reference, the coarse horizon and governor events."""

from __future__ import annotations

from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for, spin_node
from dualstage_msgs.msg import CoarseReference, FineReference, GovernorEvent, StageState


class GovernorNode(Node):
    """Skeleton: ROS adapter of the governor core (dualstage_governor.governor)."""

    def __init__(self, **kwargs):
        super().__init__('governor', **kwargs)
        self.declare_parameter('pattern_file', '', ParameterDescriptor(
            description='CSV of target points (header x,y in m, optional dwell_s)',
            read_only=True))
        self.ref_pub = self.create_publisher(FineReference, topics.REF, qos_for(topics.REF))
        self.coarse_ref_pub = self.create_publisher(
            CoarseReference, topics.COARSE_REF, qos_for(topics.COARSE_REF))
        self.events_pub = self.create_publisher(
            GovernorEvent, topics.EVENTS, qos_for(topics.EVENTS))
        self.state_sub = self.create_subscription(
            StageState, topics.STATE, self.on_state, qos_for(topics.STATE))
        self.last_state: StageState | None = None

    def on_state(self, msg: StageState) -> None:
        """Keep the latest measured state (skeleton)."""
        self.last_state = msg


def main(args: Sequence[str] | None = None) -> int:
    """Run the governor node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('governor', __doc__), args)
    return spin_node(GovernorNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
