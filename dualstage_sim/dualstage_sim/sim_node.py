"""Plant simulator node: owns /clock, integrates both stages, publishes the measured state."""

from __future__ import annotations

from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for, spin_node
from dualstage_msgs.msg import CoarseCommand, FineCommand, StageState
from rosgraph_msgs.msg import Clock


class SimNode(Node):
    """Skeleton: ROS adapter of the plant models (dualstage_sim.plants)."""

    def __init__(self, **kwargs):
        super().__init__('sim', **kwargs)
        self.declare_parameter('sim.mode', 'lockstep', ParameterDescriptor(
            description='lockstep (advance when commands arrived) or realtime (wall-clock paced)',
            read_only=True))
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, 10)
        self.state_pub = self.create_publisher(StageState, topics.STATE, qos_for(topics.STATE))
        self.coarse_sub = self.create_subscription(
            CoarseCommand, topics.COARSE_CMD, self.on_coarse_cmd, qos_for(topics.COARSE_CMD))
        self.fine_sub = self.create_subscription(
            FineCommand, topics.FINE_CMD, self.on_fine_cmd, qos_for(topics.FINE_CMD))
        self.last_coarse: CoarseCommand | None = None
        self.last_fine: FineCommand | None = None

    def on_coarse_cmd(self, msg: CoarseCommand) -> None:
        """Keep the latest coarse command (skeleton)."""
        self.last_coarse = msg

    def on_fine_cmd(self, msg: FineCommand) -> None:
        """Keep the latest fine command (skeleton)."""
        self.last_fine = msg


def main(args: Sequence[str] | None = None) -> int:
    """Run the sim node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('sim', __doc__), args)
    return spin_node(SimNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
