"""Run the four dualstage nodes in one rclpy executor (launch-free), with a message probe."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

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
                         **extra: Any):
    """
    Run governor, mpc, fine and sim nodes plus a probe in one executor until the sim is done.

    With recorder_out, a RecorderNode records the run there too. Return (sim node,
    [(topic, message)] in arrival order, wall time [s]). rclpy must be initialised by the
    caller's fixture.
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
    nodes = [GovernorNode(parameter_overrides=ov), MpcNode(parameter_overrides=ov),
             FineNode(parameter_overrides=ov)]
    if recorder_out is not None:
        from dualstage_sim.recorder_node import RecorderNode
        nodes.append(RecorderNode(str(recorder_out)))
    extra_sub = {'sim.start_subscribers': len(nodes) + 1}
    from rclpy.parameter import Parameter
    sim = SimNode(parameter_overrides=ov + [Parameter(k, value=v)
                                            for k, v in extra_sub.items()])
    if executor_kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    for n in nodes + [sim, probe]:
        executor.add_node(n)
    t0 = time.perf_counter()
    try:
        while not sim.done and time.perf_counter() - t0 < timeout_s:
            executor.spin_once(timeout_sec=0.05)
        # drain what is still queued (the probe's last messages)
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
    finally:
        wall = time.perf_counter() - t0
        executor.shutdown()
        for n in nodes + [sim, probe]:
            if hasattr(n, 'close'):
                n.close()
            n.destroy_node()
    return sim, received, wall
