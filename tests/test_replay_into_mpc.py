"""Replaying a recording into a fresh mpc node reproduces the recorded torques."""

import threading
import time

import pytest

from graph_harness import DEFAULT_PARAMS, IRREGULAR, overrides, run_graph_in_process

pytestmark = pytest.mark.ros


@pytest.fixture
def rclpy_context():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


def first_per_step(commands: list) -> list:
    """Return the first (step, ux, uy) of each step, in order."""
    seen: dict = {}
    for c in commands:
        seen.setdefault(c[0], c)
    return list(seen.values())


def test_replay_into_fresh_mpc_reproduces_recorded_torques(rclpy_context, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_mpc.mpc_node import MpcNode
    from dualstage_msgs.msg import CoarseCommand
    from dualstage_bag import bag_reader
    from dualstage_bag.replay_node import build_parser, ReplayNode

    bag = tmp_path / 'run'
    sim, received, _ = run_graph_in_process(DEFAULT_PARAMS, IRREGULAR, recorder_out=bag)
    assert sim.status == 'finished'
    recorded = [(m.message.step, m.message.torque_x_nm, m.message.torque_y_nm)
                for m in bag_reader.decode(bag, [topics.COARSE_CMD])]
    live = [(m.step, m.torque_x_nm, m.torque_y_nm) for t, m in received
            if t == topics.COARSE_CMD]
    assert recorded == live and len(recorded) > 50    # nothing lost in lockstep

    # What the MPC consumes, cut from the recording with its bytes and times unchanged: the
    # coarse references and the states of the coarse steps (25x fewer messages than every
    # state, so the replay cannot overrun a queue on a loaded host).
    from dualstage_bag.bag_writer import BagWriter
    from dualstage_sim.scenario import Scenario
    nf = Scenario.from_yaml(DEFAULT_PARAMS).plant.timing.nf
    steps = {int(m.log_time_ns) for m in bag_reader.decode(bag, [topics.STATE])
             if m.message.step % nf == 0}
    summary = bag_reader.bag_summary(bag)
    cut = tmp_path / 'mpc_inputs'
    with BagWriter(cut) as writer:
        for topic in (topics.STATE, topics.COARSE_REF):
            info = summary.topics[topic]
            writer.add_topic(topic, info.msgtype, qos=info.offered_qos_profiles)
        for m in bag_reader.read_messages(bag, [topics.STATE, topics.COARSE_REF]):
            if m.topic == topics.COARSE_REF or m.log_time_ns in steps:
                writer.write(m.topic, m.data, m.log_time_ns)
    bag = cut

    mpc = MpcNode(parameter_overrides=overrides(DEFAULT_PARAMS, IRREGULAR))
    got = []
    sink = Node('sink')
    sink.create_subscription(CoarseCommand, topics.COARSE_CMD, got.append,
                             qos_for(topics.COARSE_CMD))
    replay = ReplayNode(build_parser().parse_args(
        [str(bag), '--rate', '1', '--topics', topics.STATE, topics.COARSE_REF]))
    executor = SingleThreadedExecutor()
    for n in (mpc, sink):
        executor.add_node(n)
    # discovery is two-sided: wait until the publishers see the subscriptions and the
    # subscriptions the publishers (by progress; the deadline only guards against a hang)
    deadline = time.monotonic() + 120
    pubs = list(replay.publishers_by_topic.values()) + [mpc.cmd_pub]
    subs = [s for s in mpc.subscriptions if s.topic_name in (topics.STATE, topics.COARSE_REF)]
    subs += list(sink.subscriptions)
    assert len(subs) == 3
    while not (all(p.get_subscription_count() for p in pubs)
               and all(s.get_publisher_count() for s in subs)):
        assert time.monotonic() < deadline, 'mpc did not match the replay publishers'
        executor.spin_once(timeout_sec=0.02)
    done = threading.Event()
    thread = threading.Thread(target=lambda: (replay.play(), done.set()), daemon=True)
    thread.start()
    deadline = time.monotonic() + 120
    wanted = {r[0] for r in recorded}
    while (not done.is_set() or len({int(m.step) for m in got}) < len(wanted)) \
            and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    thread.join(timeout=60)
    executor.shutdown()
    replayed = [(m.step, m.torque_x_nm, m.torque_y_nm) for m in got]
    # one command per step: a node answers a re-sent state again (the sim re-sends a state
    # awaited past sim.resend_after_s), so how many copies a step has depends on the load
    replayed, recorded = first_per_step(replayed), first_per_step(recorded)
    assert len(replayed) == len(recorded)
    for (k, ux, uy), (k0, ux0, uy0) in zip(replayed, recorded):
        assert k == k0
        assert ux == pytest.approx(ux0, abs=1e-12) and uy == pytest.approx(uy0, abs=1e-12)
    for n in (mpc, sink, replay):
        n.destroy_node()
