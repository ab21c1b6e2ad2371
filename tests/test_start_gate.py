"""
The sim's start gate in a live graph (issue 15 item 5): tick 0 waits for the named nodes.

An extra /dualstage/state subscriber (a plotting tool) joining before the recorder must not
let the sim start: the recorder would lose the first states.
"""

import time

import pytest

from dualstage_common import topics
from graph_harness import DEFAULT_PARAMS, IRREGULAR, overrides

pytestmark = pytest.mark.ros

START_NODES = 'governor,mpc,fine,recorder'


@pytest.fixture
def rclpy_context():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


def listener(name: str, received: list, arrivals: bool = False):
    """
    Return a node called `name` that keeps every StageState it receives.

    With arrivals it subscribes to /dualstage/arrivals too, as the recorder does (the sim's
    start gate waits for the recorder on both).
    """
    from rclpy.node import Node

    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import StageState, TargetArrival
    node = Node(name)
    node.create_subscription(StageState, topics.STATE, received.append, qos_for(topics.STATE))
    if arrivals:
        node.create_subscription(TargetArrival, topics.ARRIVALS, lambda m: None,
                                 qos_for(topics.ARRIVALS))
    return node


def controllers():
    from dualstage_fine.fine_node import FineNode
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_mpc.mpc_node import MpcNode
    ov = overrides(DEFAULT_PARAMS, IRREGULAR)
    return [GovernorNode(parameter_overrides=ov), MpcNode(parameter_overrides=ov),
            FineNode(parameter_overrides=ov)]


def make_sim(**params):
    from rclpy.parameter import Parameter

    from dualstage_sim.sim_node import SimNode
    ov = overrides(DEFAULT_PARAMS, IRREGULAR, **{'sim.start_nodes': START_NODES,
                                                 'sim.start_subscribers': 4, **params})
    return SimNode(parameter_overrides=ov)


def spin_until(executor, sim, done, limit_s):
    t0 = time.perf_counter()
    sim.spin(executor, lambda: done() or time.perf_counter() - t0 > limit_s)


def shut(executor, nodes):
    executor.shutdown()
    for n in nodes:
        n.destroy_node()


def test_an_extra_subscriber_does_not_stand_in_for_the_recorder(rclpy_context):
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common.run_outcome import RunEnd
    plotted: list = []
    nodes = controllers() + [listener('plotter', plotted)]
    # (the timeout leaves discovery time to match the four subscribers, checked below)
    sim = make_sim(**{'sim.start_timeout_s': 5.0})
    executor = SingleThreadedExecutor()
    for n in nodes + [sim]:
        executor.add_node(n)
    spin_until(executor, sim, lambda: sim.state_pub.get_subscription_count() >= 4, 30.0)
    matched = sim.state_pub.get_subscription_count()
    spin_until(executor, sim, lambda: sim.done, 30.0)
    # four subscribers were matched (governor, mpc, fine, plotter), yet the sim never started
    assert matched == 4
    assert sim.done and not sim.started and sim.plants.tick == 0 and plotted == []
    assert sim.status.startswith('aborted: recorder not subscribed')
    assert sim.exit_code == RunEnd.NOT_STARTED
    shut(executor, nodes + [sim])


def test_the_sim_starts_once_the_recorder_joins_and_it_gets_tick_zero(rclpy_context):
    from rclpy.executors import SingleThreadedExecutor
    plotted: list = []
    recorded: list = []
    nodes = controllers() + [listener('plotter', plotted)]
    sim = make_sim(**{'sim.start_timeout_s': 60.0})
    executor = SingleThreadedExecutor()
    for n in nodes + [sim]:
        executor.add_node(n)
    # the controllers and the plotter are matched, the recorder is not there yet
    spin_until(executor, sim, lambda: sim.state_pub.get_subscription_count() >= 4, 30.0)
    assert sim.state_pub.get_subscription_count() == 4
    for _ in range(20):                 # several looks of the start gate (every 20 ms)
        executor.spin_once(timeout_sec=0.02)
    assert not sim.started and plotted == []
    recorder = listener('recorder', recorded, arrivals=True)
    executor.add_node(recorder)
    try:
        # a lockstep state awaited longer than sim.resend_after_s (wall time) is published
        # again by design, so a loaded machine may deliver a step twice: judge the distinct
        # steps in their order of arrival
        spin_until(executor, sim, lambda: len(distinct_steps(recorded)) >= 3, 60.0)
        assert sim.started
        assert distinct_steps(recorded)[:3] == [0, 1, 2]     # nothing lost at the start
    finally:   # a failure must not leave these nodes on the domain for the next test
        shut(executor, nodes + [recorder, sim])


def distinct_steps(states: list) -> list:
    """Return the steps of `states` without repeats, in their order of first arrival."""
    return list(dict.fromkeys(int(m.step) for m in states))


def test_the_sim_process_exit_status_says_it_never_started(tmp_path):
    # The sim executable alone: nobody subscribes, so it ends unstarted with RunEnd's status.
    import os
    import subprocess
    import sys

    from dualstage_common.run_outcome import RunEnd
    from graph_harness import ROOT
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(ROOT / p) for p in ('dualstage_common', 'dualstage_sim')]
        + [env.get('PYTHONPATH', '')])
    proc = subprocess.run(
        [sys.executable, '-m', 'dualstage_sim.sim_node', '--ros-args', '--params-file',
         str(DEFAULT_PARAMS), '-p', f'pattern_file:={IRREGULAR}',
         '-p', 'sim.start_timeout_s:=0.5'],
        env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == RunEnd.NOT_STARTED == 6, proc.stderr[-2000:]
    assert 'run aborted: governor, mpc, fine not subscribed' in proc.stderr + proc.stdout

def test_the_governor_answers_state_zero_once_its_consumers_are_matched(rclpy_context):
    # governor.start_subscribers 'mpc,fine': the coarse horizon of step 0 must not go out
    # before a node called mpc subscribes to it and one called fine to the samples (volatile
    # topics: a horizon published before is lost, and the mpc would wait for it forever)
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from dualstage_common.ros_support import qos_for
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_msgs.msg import CoarseReference, FineReference, StageState
    governor = GovernorNode(parameter_overrides=overrides(DEFAULT_PARAMS, IRREGULAR) + [
        Parameter('governor.start_subscribers', value='mpc,fine')])
    sim = Node('sim')
    state_pub = sim.create_publisher(StageState, topics.STATE, qos_for(topics.STATE))
    horizons: list = []
    mpc = Node('mpc')
    executor = SingleThreadedExecutor()
    for n in (governor, sim, mpc):
        executor.add_node(n)

    def publish_state_zero(spins: int = 10) -> None:
        state = StageState()
        state.step = 0
        state_pub.publish(state)
        for _ in range(spins):
            executor.spin_once(timeout_sec=0.01)

    def spin_for(done, limit_s: float = 30.0) -> None:
        t0 = time.perf_counter()
        while not done() and time.perf_counter() - t0 < limit_s:
            executor.spin_once(timeout_sec=0.01)

    spin_for(lambda: state_pub.get_subscription_count() >= 1)
    publish_state_zero()
    mpc.create_subscription(CoarseReference, topics.COARSE_REF, horizons.append,
                            qos_for(topics.COARSE_REF))
    publish_state_zero()                 # the mpc listens, the fine node does not yet
    assert governor.next_k == 0 and horizons == []
    fine = Node('fine')
    samples: list = []
    fine.create_subscription(FineReference, topics.REF, samples.append, qos_for(topics.REF))
    executor.add_node(fine)
    publish_state_zero()
    spin_for(lambda: len(horizons) >= 2 and len(samples) >= governor.nf)
    # state 0 answered once, from the start: steps 0 and 1, the first period's samples
    assert [int(m.step) for m in horizons] == [0, 1]
    assert int(samples[0].step) == 0 and len(samples) >= governor.nf
    shut(executor, [governor, sim, mpc, fine])
