"""Run the four dualstage nodes in one rclpy executor (launch-free), with a message probe."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from dualstage_common import topics
from dualstage_common.params import load_params_yaml

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PARAMS = ROOT / 'config' / 'default.yaml'
GRID = ROOT / 'config' / 'patterns' / 'grid.csv'
IRREGULAR = ROOT / 'config' / 'patterns' / 'irregular.csv'


def overrides(params: Path, pattern: Path, **extra: Any) -> list:
    """Return rclpy Parameter overrides for every node from a params YAML and a pattern."""
    from rclpy.parameter import Parameter
    flat = load_params_yaml(params)
    flat['pattern_file'] = str(pattern)
    flat.update(extra)
    return [Parameter(k, value=v) for k, v in flat.items()]


def run_graph_in_process(params: Path, pattern: Path, timeout_s: float = 300.0,
                         executor_kind: str = 'single', recorder_out: Path | None = None,
                         node_args: dict[str, list[str]] | None = None,
                         make_extra_nodes: Callable[[], list] | None = None,
                         hook: Callable[..., None] | None = None,
                         nodes_out: dict | None = None, **extra: Any):
    """
    Run governor, mpc, fine and sim nodes plus a probe in one executor until the sim is done.

    With recorder_out, a RecorderNode records the run there too. Fault tests: node_args gives
    a node ('governor', 'mpc', 'fine') extra ROS arguments (e.g. topic remaps onto a test
    relay); make_extra_nodes() returns more nodes to spin (relays); hook(sim, nodes,
    executor) runs after every spin (e.g. to kill a node mid-run); nodes_out receives the
    nodes by name. Return (sim node, [(topic, message)] in arrival order, wall time [s]).
    rclpy must be initialised by the caller's fixture.
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from dualstage_common.ros_support import qos_for
    from dualstage_fine.fine_node import FineNode
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_mpc.mpc_node import MpcNode
    from dualstage_msgs import msg as dmsg
    from dualstage_sim.sim_node import SimNode

    ov = overrides(params, pattern, **extra)
    received: list[tuple[str, Any]] = []
    probe = Node('probe')
    for topic, type_name in topics.TOPIC_TYPES.items():
        cls = getattr(dmsg, type_name.rsplit('/', 1)[1])
        probe.create_subscription(cls, topic, lambda m, t=topic: received.append((t, m)),
                                  qos_for(topic))
    node_args = node_args or {}

    def args(name: str) -> dict:
        return {'cli_args': ['--ros-args', *node_args[name]]} if name in node_args else {}

    named = {'governor': GovernorNode(parameter_overrides=ov, **args('governor')),
             'mpc': MpcNode(parameter_overrides=ov, **args('mpc')),
             'fine': FineNode(parameter_overrides=ov, **args('fine'))}
    if nodes_out is not None:
        nodes_out.update(named)
    nodes = list(named.values())
    if make_extra_nodes is not None:
        nodes.extend(make_extra_nodes())
    if recorder_out is not None:
        from dualstage_bag.recorder_node import RecorderNode
        nodes.append(RecorderNode(str(recorder_out)))
    # the sim waits for every node that listens to the state, by name, probe included,
    # unless the caller says otherwise (a node whose state subscription is remapped onto a
    # relay is not one of them)
    from rclpy.parameter import Parameter
    listeners = [n.get_name() for n in nodes + [probe]
                 if any(sub.topic_name == topics.STATE for sub in n.subscriptions)]
    start = {} if 'sim.start_subscribers' in extra or 'sim.start_nodes' in extra else {
        'sim.start_nodes': ','.join(listeners), 'sim.start_subscribers': len(listeners)}
    sim = SimNode(parameter_overrides=ov + [Parameter(k, value=v) for k, v in start.items()])
    if executor_kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    for n in nodes + [sim, probe]:
        executor.add_node(n)
    t0 = time.perf_counter()
    try:
        def should_stop() -> bool:
            if hook is not None:
                hook(sim, named, executor)
            return time.perf_counter() - t0 >= timeout_s

        sim.spin(executor, should_stop)    # the sim's loop: lockstep re-sends and watchdogs
        # drain what is still queued (the probe's last messages): one callback per spin_once,
        # so spin for a while rather than a number of times
        drain_until = time.perf_counter() + 0.5
        while time.perf_counter() < drain_until:
            executor.spin_once(timeout_sec=0.01)
    finally:
        wall = time.perf_counter() - t0
        executor.shutdown()
        for n in nodes + [sim, probe]:
            if getattr(n, 'killed', False):
                continue
            if hasattr(n, 'close'):
                n.close()
            n.destroy_node()
    return sim, received, wall
