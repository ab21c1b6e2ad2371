"""
Several dualstage nodes in one process and one rclpy executor (like ROS 2 composition).

The same node classes as the separate executables, with the same parameters and topics; only
the processes differ: on a machine with few cores the Python interpreters of the
multi-process graph compete for the CPU and every message crosses a process boundary, while
messages between the nodes of one process stay in one DDS participant and one executor serves
every callback. With the sim among the nodes it paces the run (lockstep or realtime) as in its
own process and the process exits with the sim's status; without it, the nodes spin until
shut down. Bringup starts it with `--composed all` (governor, mpc, fine, sim) or
`--composed split` (governor + mpc, and fine + sim: the 1 kHz loop in a process of its own,
never blocked by a governor step or an MPC solve); the recorder stays a process of its own.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
from typing import Sequence

from dualstage_common import topics
from dualstage_common.cli import EXECUTOR_ENV, make_parser, parse_args, PROFILE_ENV
from dualstage_common.scheduling import rt_priority_from_env, set_fifo_priority

# Subscribers per topic once the recorder has matched it too (governor, mpc, fine and sim in
# this process; the recorder subscribes to every /dualstage topic).
EXPECTED_SUBSCRIBERS = {
    topics.REF: 3,          # fine, sim (arrivals), recorder
    topics.COARSE_REF: 2,   # mpc, recorder
    topics.EVENTS: 2,       # sim, recorder
    topics.COARSE_CMD: 3,   # sim, fine, recorder
    topics.FINE_CMD: 2,     # sim, recorder
    topics.ARRIVALS: 1,     # recorder
}
# /dualstage/state subscribers the sim waits for: governor, mpc, fine and the recorder.
STATE_SUBSCRIBERS = 4


NODES = ('governor', 'mpc', 'fine', 'sim')


def parse_nodes(text: str) -> list[str]:
    """Return the node names of a comma-separated list (each of NODES, at most once)."""
    names = [n.strip() for n in text.split(',') if n.strip()]
    bad = [n for n in names if n not in NODES]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f'--nodes: a comma-separated subset of {",".join(NODES)}, got {text!r}')
    return names


def build_parser():
    """Return the command line (ROS arguments after --ros-args)."""
    parser = make_parser('graph', __doc__)
    parser.add_argument('--nodes', default=','.join(NODES),
                        help='comma-separated nodes to run here (default: %(default)s)')
    parser.add_argument('--executor', choices=('events', 'single'),
                        default=os.environ.get(EXECUTOR_ENV, 'events'),
                        help='rclpy executor serving all four nodes (default: %(default)s)')
    parser.add_argument('--match-timeout', type=float, default=30.0, metavar='S',
                        help='wall seconds to wait for the recorder to match every topic '
                        'before the sim may start (default: %(default)s)')
    parser.add_argument('--no-recorder', action='store_true',
                        help='do not wait for a recorder (the sim starts with the three '
                        'controller nodes listening)')
    return parser


def wait_for_subscribers(executor, node, expected: dict, timeout_s: float) -> list:
    """Spin until every topic has its expected subscribers; return the ones still short."""
    deadline = time.monotonic() + timeout_s
    while True:
        short = [t for t, n in expected.items() if node.count_subscribers(t) < n]
        if not short or time.monotonic() >= deadline:
            return short
        executor.spin_once(timeout_sec=0.05)


def main(args: Sequence[str] | None = None) -> int:
    """Run the four nodes in one executor until the sim ends the run; return its status."""
    options, ros_argv = parse_args(build_parser(), args)
    try:
        names = parse_nodes(options.nodes)
    except ValueError as exc:
        print(f'graph: error: {exc}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from dualstage_common.ros_support import init_rclpy, make_executor, spin_until_shutdown
    from dualstage_fine.fine_node import FineNode
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_mpc.mpc_node import MpcNode
    from dualstage_sim.sim_node import SimNode

    stop = init_rclpy(ros_argv)  # SIGINT/SIGTERM end the loops; then destroy, shutdown
    nodes = []
    try:
        try:
            classes = {'governor': GovernorNode, 'mpc': MpcNode, 'fine': FineNode}
            nodes = [classes[n]() for n in names if n != 'sim']
            recorder = 0 if options.no_recorder else 1
            sim = None
            if 'sim' in names:
                # the sim owns /clock and runs on its own (steady) time
                sim = SimNode(parameter_overrides=[
                    Parameter('use_sim_time', value=False),
                    Parameter('sim.start_subscribers', value=STATE_SUBSCRIBERS - 1 + recorder)])
                nodes.append(sim)
        except ValueError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        executor = make_executor(options.executor)
        for node in nodes:
            executor.add_node(node)
        # what exists now (modules, nodes, configs) lives for the whole run: keep it out of
        # the cyclic collector's full passes, which would otherwise pause the loop
        gc.collect()
        gc.freeze()
        problems = set_fifo_priority(rt_priority_from_env())
        if problems:
            nodes[0].get_logger().warning(f'SCHED_FIFO not set: {problems[0]}')
        nodes[0].get_logger().info(f'graph: {", ".join(names)} in one {options.executor} '
                                   'executor')
        if sim is None:
            spin_until_shutdown(executor, stop=stop)
            if stop.requested:  # e.g. the governor's HALTED event, context still valid
                for node in nodes:
                    if hasattr(node, 'on_stop_signal'):
                        node.on_stop_signal(signal.Signals(stop.signal).name)
                executor.spin_once(timeout_sec=0.05)
            return 0
        if recorder:  # the sim's process starts last: every other process is up by now
            short = wait_for_subscribers(executor, sim, EXPECTED_SUBSCRIBERS,
                                         options.match_timeout)
            if short:
                sim.get_logger().warning(f'no recorder subscription on {", ".join(short)} '
                                         f'after {options.match_timeout} s; starting anyway')
        profile_dir = os.environ.get(PROFILE_ENV)
        if profile_dir:
            import cProfile
            profiler = cProfile.Profile()
            profiler.runcall(sim.spin, executor, lambda: stop.requested or not rclpy.ok())
            os.makedirs(profile_dir, exist_ok=True)
            profiler.dump_stats(os.path.join(profile_dir, f'graph_{"_".join(names)}.prof'))
        else:
            sim.spin(executor, lambda: stop.requested or not rclpy.ok())
        return sim.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()


if __name__ == '__main__':
    raise SystemExit(main())
