"""rclpy helpers shared by the dualstage nodes: QoS profiles and the Jazzy spin idiom."""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable, Sequence

from rcl_interfaces.msg import ParameterDescriptor

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dualstage_common import topics
from dualstage_common.plant_config import AXES, CoarseAxisConfig, FineAxisConfig, PlantConfig
from dualstage_common.plant_config import TimingConfig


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
    A configuration error while building the node (ValueError) is one line on stderr and
    exit code 2: no node publishes with an invalid configuration.
    """
    return _run_node(make_node, ros_argv, lambda node, executor: executor.spin())


def run_until_done(make_node: Callable[[], Node], ros_argv: Sequence[str]) -> int:
    """
    Like spin_node, but the node runs itself (`node.spin(executor, should_stop)`).

    The exit code is the node's `exit_code` once its run ended (0 when it has none).
    """
    return _run_node(make_node, ros_argv,
                     lambda node, executor: node.spin(executor, lambda: not rclpy.ok()))


def _run_node(make_node: Callable[[], Node], ros_argv: Sequence[str],
              body: Callable[[Node, SingleThreadedExecutor], None]) -> int:
    rclpy.init(args=list(ros_argv))
    node = None
    try:
        try:
            node = make_node()
        except ValueError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        body(node, executor)
        return int(getattr(node, 'exit_code', 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def declare_config(node: Node, cls: type, prefix: str) -> dict[str, Any]:
    """
    Declare every field of config dataclass cls as a read-only ROS parameter under prefix.

    Defaults, descriptions and ranges come from the dataclass (params.param_field); the
    typing is dynamic so that the dataclass, not rclpy, validates and reports a bad value.
    Return the flat dotted values (overrides from --params-file applied).
    """
    flat: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        meta = f.metadata or {}
        desc = ParameterDescriptor(
            description=str(meta.get('description', '')), read_only=True,
            dynamic_typing=True)
        name = f'{prefix}{f.name}'
        param = node.declare_parameter(name, f.default, desc)
        flat[name] = param.value
    return flat


def declare_plant(node: Node) -> PlantConfig:
    """Declare timing.*, coarse.{x,y}.* and fine.{x,y}.* and return the PlantConfig."""
    flat = declare_config(node, TimingConfig, 'timing.')
    for axis in AXES:
        flat.update(declare_config(node, CoarseAxisConfig, f'coarse.{axis}.'))
        flat.update(declare_config(node, FineAxisConfig, f'fine.{axis}.'))
    return PlantConfig.from_params(flat, f'{node.get_name()} node')
