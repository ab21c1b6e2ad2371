"""rclpy helpers shared by the dualstage nodes: QoS profiles and the Jazzy spin idiom."""

from __future__ import annotations

from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dualstage_common import topics


def qos_for(topic: str) -> QoSProfile:
    """Return the QoS of a /dualstage topic: reliable, volatile, KEEP_LAST(depth of topic)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=topics.QOS_DEPTH[topic],
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def spin_node(make_node: Callable[[], Node], ros_argv: Sequence[str]) -> int:
    """
    Initialise rclpy with ros_argv, spin the node that make_node builds, shut down cleanly.

    Jazzy idiom: init, spin, stop on Ctrl-C or external shutdown, try_shutdown in any case.
    """
    rclpy.init(args=list(ros_argv))
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
