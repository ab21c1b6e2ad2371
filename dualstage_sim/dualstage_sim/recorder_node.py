"""Recorder node: writes every /dualstage/* topic to one MCAP file (ros2 profile, cdr)."""

from __future__ import annotations

import importlib
from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for, spin_node


def message_class(type_name: str):
    """Return the message class for 'pkg/msg/Type'."""
    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


class RecorderNode(Node):
    """Skeleton: subscribes to every /dualstage topic (raw); the MCAP writer comes later."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.declare_parameter('output', 'out/run.mcap', ParameterDescriptor(
            description='MCAP file to write', read_only=True))
        self.received = {topic: 0 for topic in topics.TOPIC_TYPES}
        self.subs = [
            self.create_subscription(
                message_class(type_name), topic,
                lambda data, topic=topic: self.on_message(topic, data),
                qos_for(topic), raw=True)
            for topic, type_name in topics.TOPIC_TYPES.items()]

    def on_message(self, topic: str, data: bytes) -> None:
        """Count a serialized message (skeleton)."""
        self.received[topic] += 1


def main(args: Sequence[str] | None = None) -> int:
    """Run the recorder node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('recorder', __doc__), args)
    return spin_node(RecorderNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
