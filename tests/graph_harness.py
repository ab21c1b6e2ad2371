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


# Realtime watchdogs for tests that check the structure of a realtime run, not its timing:
# 30 s of wall time without a command, far beyond any stall of a loaded machine (0.5 s, the
# default, was seen to pass under load: the run then ends in a safe stop, correctly, but it is
# not the run the test looks at). A dead node is not what these tests are about.
LOADED_MACHINE_WATCHDOGS = {'sim.watchdog_s': 30.0, 'sim.governor_watchdog_s': 30.0}
# Lockstep: the nodes' wall-clock reference timeouts and the sim's command timeout for a test
# whose graph runs beside a load spike it makes itself (a second bringup, a message flood); the
# order of config/default.yaml kept (the nodes' 10 s under the sim's 40 s)
LOADED_MACHINE_LOCKSTEP = {'mpc.ref_timeout_s': 10.0, 'fine_pid.ref_timeout_s': 10.0,
                           'sim.lockstep_timeout_s': 40.0}


def params_file(path: Path, base: Path = DEFAULT_PARAMS, **dotted: Any) -> Path:
    """Write `base` with the dotted parameters replaced (e.g. sim.watchdog_s) to path."""
    import yaml
    doc = yaml.safe_load(Path(base).read_text())
    for key, value in dotted.items():
        node = doc['/**']['ros__parameters']
        *groups, leaf = key.split('.')
        for group in groups:
            node = node[group]
        if leaf not in node:
            raise KeyError(f'{key}: not in {base}')
        node[leaf] = value
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def overrides(params: Path, pattern: Path, **extra: Any) -> list:
    """Return rclpy Parameter overrides for every node from a params YAML and a pattern."""
    from rclpy.parameter import Parameter
    flat = load_params_yaml(params)
    flat['pattern_file'] = str(pattern)
    # one process: a subscription is matched when it is created, so the governor need not
    # wait for its consumers (the remap tests put relays in their place)
    flat['governor.start_subscribers'] = ''
    flat.update(extra)
    return [Parameter(k, value=v) for k, v in flat.items()]


def run_graph_in_process(params: Path, pattern: Path, timeout_s: float = 300.0,
                         executor_kind: str = 'events', recorder_out: Path | None = None,
                         node_args: dict[str, list[str]] | None = None,
                         make_extra_nodes: Callable[[], list] | None = None,
                         hook: Callable[..., None] | None = None,
                         nodes_out: dict | None = None, **extra: Any):
    """
    Run governor, mpc, fine and sim nodes plus a probe in one executor until the sim is done.

    The executor is rclpy's EventsExecutor unless executor_kind is 'single': the one bringup
    and the composed graph use by default (--executor events), and about 2x (irregular) to
    4x (grid) faster than the SingleThreadedExecutor in lockstep, which
    test_graph_lockstep.py runs too (issue 17.4: suite time).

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
        drain(executor, received)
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


def spin_until(executor, condition: Callable[[], bool], timeout_s: float = 60.0) -> bool:
    """
    Spin executor until condition() or timeout_s of wall time; return condition().

    Progress ends the wait; the timeout only guards a hang.
    """
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return condition()


def drain(executor, received: list, quiet_s: float = 0.5, cap_s: float = 60.0) -> None:
    """
    Spin until the probe has received nothing new for quiet_s, at most cap_s.

    The nodes share one process (Fast DDS delivers to a local reader at publication), so
    what the sim published is already queued: it is taken one callback per spin_once. The
    end is judged by progress, not by a fixed wall time, which a loaded machine would
    stretch; cap_s only guards against a probe that never goes quiet.
    """
    cap = time.perf_counter() + cap_s
    seen = len(received)
    quiet_since = time.perf_counter()
    while time.perf_counter() < cap:
        executor.spin_once(timeout_sec=0.02)
        now = time.perf_counter()
        if len(received) != seen:
            seen = len(received)
            quiet_since = now
        elif now - quiet_since >= quiet_s:
            return
