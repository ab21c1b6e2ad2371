"""Coarse MPC node: turns the governor horizon and the measured state into torques."""

from __future__ import annotations

from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for, spin_node
from dualstage_msgs.msg import CoarseCommand, CoarseReference, StageState


class MpcNode(Node):
    """Skeleton: ROS adapter of the MPC core (dualstage_mpc.mpc)."""

    def __init__(self, **kwargs):
        super().__init__('mpc', **kwargs)
        self.declare_parameter('mpc.solver', 'osqp', ParameterDescriptor(
            description='QP solver backend: osqp or pqp', read_only=True))
        self.cmd_pub = self.create_publisher(
            CoarseCommand, topics.COARSE_CMD, qos_for(topics.COARSE_CMD))
        self.ref_sub = self.create_subscription(
            CoarseReference, topics.COARSE_REF, self.on_coarse_ref, qos_for(topics.COARSE_REF))
        self.state_sub = self.create_subscription(
            StageState, topics.STATE, self.on_state, qos_for(topics.STATE))
        self.last_ref: CoarseReference | None = None
        self.last_state: StageState | None = None

    def on_coarse_ref(self, msg: CoarseReference) -> None:
        """Keep the latest horizon (skeleton)."""
        self.last_ref = msg

    def on_state(self, msg: StageState) -> None:
        """Keep the latest measured state (skeleton)."""
        self.last_state = msg


def main(args: Sequence[str] | None = None) -> int:
    """Run the mpc node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('mpc', __doc__), args)
    return spin_node(MpcNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
