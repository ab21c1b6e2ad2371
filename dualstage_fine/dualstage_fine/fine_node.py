"""Fine-stage node: PID with model feedforward tracking ref - y_s (eq. 1) every Tf."""

from __future__ import annotations

from typing import Sequence

from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for, spin_node
from dualstage_msgs.msg import FineCommand, FineReference, StageState


class FineNode(Node):
    """Skeleton: ROS adapter of the fine-stage core (dualstage_fine.pid)."""

    def __init__(self, **kwargs):
        super().__init__('fine', **kwargs)
        self.cmd_pub = self.create_publisher(
            FineCommand, topics.FINE_CMD, qos_for(topics.FINE_CMD))
        self.ref_sub = self.create_subscription(
            FineReference, topics.REF, self.on_ref, qos_for(topics.REF))
        self.state_sub = self.create_subscription(
            StageState, topics.STATE, self.on_state, qos_for(topics.STATE))
        self.last_ref: FineReference | None = None
        self.last_state: StageState | None = None

    def on_ref(self, msg: FineReference) -> None:
        """Keep the latest reference sample (skeleton)."""
        self.last_ref = msg

    def on_state(self, msg: StageState) -> None:
        """Keep the latest measured state (skeleton)."""
        self.last_state = msg


def main(args: Sequence[str] | None = None) -> int:
    """Run the fine node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('fine', __doc__), args)
    return spin_node(FineNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
