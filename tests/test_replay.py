"""The replay node: recorded bytes back onto their topics, in order, timed, filtered."""

from collections import Counter
from pathlib import Path
import subprocess
import sys
import threading
import time

import pytest

from dualstage_bag import bag_reader
from dualstage_bag.bag_writer import BagWriter

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
T0_NS = 5_000_000_000  # the recording starts at sim time 5 s
TICK_NS = 2_000_000  # 2 ms between state samples
N_STATE = 100  # 0.2 s of recording


@pytest.fixture
def recording(tmp_path):
    """Write a small bag: state every 2 ms, coarse_cmd every 5th tick, 2 events."""
    from rclpy.serialization import serialize_message

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import CoarseCommand, GovernorEvent, StageState
    from dualstage_bag.recorder_node import offered_qos

    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        for topic in (topics.STATE, topics.COARSE_CMD, topics.EVENTS):
            writer.add_topic(topic, topics.TOPIC_TYPES[topic], qos=offered_qos(qos_for(topic)))
        for i in range(N_STATE):
            t = T0_NS + i * TICK_NS
            sec, nsec = divmod(t, 1_000_000_000)
            state = StageState(step=i, coarse_pos_x_m=1e-3 * i)
            state.header.stamp.sec, state.header.stamp.nanosec = sec, nsec
            writer.write(topics.STATE, serialize_message(state), t)
            if i % 5 == 0:
                cmd = CoarseCommand(step=i // 5, torque_x_nm=0.01 * i)
                cmd.header.stamp = state.header.stamp
                writer.write(topics.COARSE_CMD, serialize_message(cmd), t)
            if i in (10, 90):
                event = GovernorEvent(step=i, kind=2, target_index=i, cause=f'reached {i}')
                event.header.stamp = state.header.stamp
                writer.write(topics.EVENTS, serialize_message(event), t)
    return path


def options(*argv):
    """
    Return parsed replay options; --wait-acked 120 unless given (the end waits for the
    acknowledgements by progress: a loaded machine may take longer than the default 2 s).
    """
    from dualstage_bag.replay_node import build_parser
    argv = [*map(str, argv)]
    if '--wait-acked' not in argv:
        argv += ['--wait-acked', '120']
    return build_parser().parse_args(argv)


def deep(qos, depth=1000):
    """Return qos with a deep queue: the test checks replay, not its own scheduling."""
    qos.depth = depth
    return qos


def both_sides_matched(replay, subscriptions):
    """
    Return True once the replay's publishers and the given subscriptions have matched.

    Discovery is two-sided: a publisher may see a subscription before that subscription
    accepts its messages, so a test that publishes at once may lose the first ones.
    """
    return all(p.get_subscription_count() for p in replay.publishers_by_topic.values()) and \
        all(sub.get_publisher_count() for sub in subscriptions)


class Sink:
    """A raw subscriber on every topic of the recording (and /clock): what arrives, when."""

    def __init__(self, context, topic_types):
        import rclpy
        from rosgraph_msgs.msg import Clock

        from dualstage_common.ros_support import qos_for
        from dualstage_bag.recorder_node import message_class
        self.node = rclpy.create_node('sink', context=context)
        self.got = {topic: [] for topic in topic_types}
        self.arrival = []
        self.clock = []
        self.subs = {}
        for topic, type_name in topic_types.items():
            self.subs[topic] = self.node.create_subscription(
                message_class(type_name), topic,
                lambda data, topic=topic: self._on(topic, data), deep(qos_for(topic)), raw=True)
        self.node.create_subscription(Clock, '/clock', self.clock.append, 10)

    def _on(self, topic, data):
        self.got[topic].append(data)
        self.arrival.append(time.monotonic())


def play_into(context, replay, sink, expected, timeout=120.0):
    """
    Play `replay` in a thread while spinning `sink` until `expected` messages arrived.

    Ends by progress (the count, and the replay's end); `timeout` only guards against a hang.
    """
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sink.node)
    played = [sink.subs[t] for t in replay.publishers_by_topic]
    deadline = time.monotonic() + timeout
    while not both_sides_matched(replay, played):
        assert time.monotonic() < deadline, 'sink did not match the replay publishers'
        executor.spin_once(timeout_sec=0.02)
    done = threading.Event()
    started = time.monotonic()
    thread = threading.Thread(target=lambda: (replay.play(), done.set()), daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout
    while (sum(map(len, sink.got.values())) < expected or not done.is_set()) \
            and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    ended = time.monotonic()
    for _ in range(20):  # a little more for anything still in flight
        executor.spin_once(timeout_sec=0.01)
    thread.join(timeout=timeout)
    executor.shutdown()
    return started, ended


def recorded(path, topics=None):
    """Return topic -> [data] of a recording."""
    out = {}
    for m in bag_reader.read_messages(path):
        if topics is None or m.topic in topics:
            out.setdefault(m.topic, []).append(m.data)
    return out


def test_replays_every_message_in_order_with_the_same_bytes(recording, ros_context):
    """Count, per-topic order and payload bytes equal the recording; rate 2 halves the time."""
    from dualstage_bag.replay_node import ReplayNode
    summary = bag_reader.bag_summary(recording)
    replay = ReplayNode(options(recording, '--rate', 2.0, '--clock', 200), context=ros_context)
    sink = Sink(ros_context, summary.types)
    started, _ = play_into(ros_context, replay, sink, summary.message_count)
    assert sink.got == recorded(recording)
    assert replay.published == summary.counts
    # timing: 0.198 s of recording at rate 2 take at least 0.099 s (the replay never runs
    # ahead of its schedule; how late it may fall depends on the machine: reported, not
    # bounded here); the schedule itself is test_schedule_scales_the_recorded_timing's
    assert sink.arrival[-1] - started >= (N_STATE - 1) * TICK_NS / 2 / 1e9 - 1e-3
    assert replay.max_lag_s >= 0 and replay.unacked == []
    # /clock: recorded sim time, non-decreasing, from the first to about the last stamp
    stamps = [c.clock.sec * 10**9 + c.clock.nanosec for c in sink.clock]
    assert stamps and stamps == sorted(stamps)
    assert T0_NS <= stamps[0] and stamps[-1] <= T0_NS + (N_STATE + 50) * TICK_NS
    replay.destroy_node()
    sink.node.destroy_node()


def test_schedule_scales_the_recorded_timing(recording, ros_context):
    """The node's schedule: offsets (t - t0 - offset) / rate, filtered, in log-time order."""
    from dualstage_common import topics
    from dualstage_bag.replay_node import ReplayNode
    replay = ReplayNode(options(recording, '--rate', 2.5, '--start-offset', 0.05,
                                '--topics', topics.STATE), context=ros_context)
    items = list(replay.schedule())
    t_ref = T0_NS + 50_000_000
    assert [i.log_time_ns for i in items] == [T0_NS + k * TICK_NS for k in range(25, N_STATE)]
    for item in items:
        assert item.topic == topics.STATE
        assert item.wall_offset_s == pytest.approx((item.log_time_ns - t_ref) / 1e9 / 2.5,
                                                   abs=1e-12)
    replay.destroy_node()


def test_topic_filter_and_start_offset(recording, ros_context):
    """--topics plays only those; --start-offset skips the first seconds of the recording."""
    from dualstage_common import topics
    from dualstage_bag.replay_node import ReplayNode
    summary = bag_reader.bag_summary(recording)
    replay = ReplayNode(options(recording, '--rate', 4, '--start-offset', 0.1,
                                '--topics', topics.STATE, topics.EVENTS), context=ros_context)
    assert sorted(replay.publishers_by_topic) == sorted([topics.STATE, topics.EVENTS])
    sink = Sink(ros_context, summary.types)
    expected = {t: [m.data for m in bag_reader.read_messages(recording, [t])
                    if m.log_time_ns >= T0_NS + 100_000_000] for t in (topics.STATE,
                                                                       topics.EVENTS)}
    play_into(ros_context, replay, sink, sum(map(len, expected.values())))
    assert sink.got[topics.COARSE_CMD] == []
    assert sink.got[topics.STATE] == expected[topics.STATE] and len(expected[topics.STATE]) == 50
    assert sink.got[topics.EVENTS] == expected[topics.EVENTS] and len(expected[topics.EVENTS]) == 1
    replay.destroy_node()
    sink.node.destroy_node()


def test_replay_into_the_recorder_reproduces_the_recording(recording, ros_context, tmp_path):
    """Recording -> replay -> recorder gives the same messages and log times (with loop x2)."""
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_bag.recorder_node import RecorderNode
    from dualstage_bag.replay_node import ReplayNode
    replay = ReplayNode(options(recording, '--rate', 5, '--loop'), context=ros_context)
    recorder = RecorderNode(str(tmp_path / 'again'), context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    played = [recorder.subs[list(topics.TOPIC_TYPES).index(t)]
              for t in replay.publishers_by_topic]
    deadline = time.monotonic() + 120
    while not both_sides_matched(replay, played):
        assert time.monotonic() < deadline
        executor.spin_once(timeout_sec=0.02)
    stop = threading.Event()
    thread = threading.Thread(target=replay.play, args=(stop,), daemon=True)
    thread.start()
    # by progress: two whole loops played (a third may be cut short), then everything the
    # replay published is in (reliable, deep queues: nothing may be missing)
    deadline = time.monotonic() + 120
    while replay.loops < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    stop.set()
    thread.join(timeout=60)
    published = sum(replay.published.values())
    while sum(recorder.received.values()) < published and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    assert sum(recorder.received.values()) == published
    report = recorder.close()
    executor.shutdown()
    again = list(bag_reader.read_messages(tmp_path / 'again'))
    first = list(bag_reader.read_messages(recording))
    assert replay.loops >= 2
    counts = Counter((m.topic, m.log_time_ns, m.data) for m in again)
    assert set(counts) == {(m.topic, m.log_time_ns, m.data) for m in first}
    assert min(counts.values()) >= 2  # every message of both loops, none lost
    # loops repeat the steps (duplicates), they do not leave gaps: nothing counted lost
    assert report['lost_total'] == 0 and report['topics'][topics.STATE]['steps']['first'] == 0
    recorder.destroy_node()
    replay.destroy_node()


def test_cli_refuses_bad_options_and_answers_help(recording):
    """--rate 0 and a missing bag are usage errors (exit 2); --help needs no ROS."""
    from dualstage_bag import replay_node
    assert replay_node.main([str(recording), '--rate', '0']) == replay_node.EXIT_USAGE
    assert replay_node.main([str(recording.parent / 'missing')]) == replay_node.EXIT_USAGE
    proc = subprocess.run([sys.executable, '-m', 'dualstage_bag.replay_node', '--help'],
                          capture_output=True, text=True, timeout=60,
                          cwd=recording.parent, env=_env())
    assert proc.returncode == 0 and '--start-offset' in proc.stdout


def _env():
    import os
    paths = [str(ROOT / p) for p in ('dualstage_common', 'dualstage_sim', 'dualstage_bag',
                                     'dualstage_bringup')]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [*paths, *filter(None, [os.environ.get('PYTHONPATH')])]))


def same_payload(received: bytes, recorded: bytes) -> bool:
    """
    True if received is recorded, up to the transport's padding to 4 bytes.

    The fixture serializes with rclpy (no padding); the transport pads the CDR payload to a
    multiple of 4 with zeros (a real recording holds the padded bytes already).
    """
    pad = received[len(recorded):]
    return received[:len(recorded)] == recorded and len(pad) < 4 and not any(pad)


LONG_TICKS = 3000    # 3 s at 1 ms: state, ref and fine_cmd every tick, the 40 Hz topics
HOGS = 2             # busy-loop processes: both cores of a 2-core machine at 100 %


@pytest.fixture
def long_recording(tmp_path):
    """Write a run-like bag: every stepped topic with consecutive steps (9,240 messages)."""
    from rclpy.serialization import serialize_message

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import message_class, offered_qos

    path = tmp_path / 'long'
    every = {topics.STATE: 1, topics.REF: 1, topics.FINE_CMD: 1, topics.COARSE_CMD: 25,
             topics.COARSE_REF: 25}
    with BagWriter(path) as writer:
        for topic in every:
            writer.add_topic(topic, topics.TOPIC_TYPES[topic], qos=offered_qos(qos_for(topic)))
        messages = {t: message_class(topics.TOPIC_TYPES[t])() for t in every}
        for i in range(LONG_TICKS):
            t = T0_NS + i * 1_000_000
            for topic, n in every.items():
                if i % n:
                    continue
                msg = messages[topic]
                msg.step = i // n
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
                writer.write(topic, serialize_message(msg), t)
    return path


@pytest.mark.slow
@pytest.mark.process
def test_replay_into_a_recorder_process_under_load_loses_nothing_or_reports_it(
        long_recording, ros_context, tmp_path):
    """
    Replay at 4x (12,000 msgs/s) into a recorder process while busy loops hold both cores.

    Either nothing is lost (the bag equals the recording; the replay's flow control lets it
    fall behind instead), or every loss is counted: per topic, distinct steps recorded +
    lost = the recording's messages, the LOST line, exit status 3. Never a silent loss.
    """
    import json
    import signal

    from dualstage_bag.recorder_node import counts_path, EXIT_LOST
    from dualstage_bag.replay_node import ReplayNode
    from paced_publisher import RECORDER, recorder_env, recorder_matched

    summary = bag_reader.bag_summary(long_recording)
    out = tmp_path / 'again'
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(HOGS)]
    rec = subprocess.Popen([*RECORDER, '--out', str(out), '--check-commands'],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=recorder_env(), cwd=tmp_path)
    replay = None
    try:
        replay = ReplayNode(options(long_recording, '--rate', 4), context=ros_context)
        recorder_matched(rec, names=tuple(summary.topics))()
        deadline = time.monotonic() + 120
        while not all(p.get_subscription_count() for p in replay.publishers_by_topic.values()):
            assert time.monotonic() < deadline, 'the replay did not see the recorder'
            time.sleep(0.01)
        assert replay.play()
        # play() returned once every message was acknowledged (--wait-acked): all are in the
        # recorder's queue or recorded; on SIGTERM it takes what is queued, then closes
        rec.send_signal(signal.SIGTERM)
        stdout, stderr = rec.communicate(timeout=120)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        if replay is not None:
            replay.destroy_node()
    print('replay:', replay.published, 'max lag', round(replay.max_lag_s, 3), 's;',
          *replay.warnings())
    assert replay.published == summary.counts and replay.unacked == []
    counts = json.loads(counts_path(out).read_text())
    print('recorder:', rec.returncode, counts['lost_total'], 'lost;', stderr.strip()[-500:])
    for topic, expected in summary.counts.items():
        row = counts['topics'][topic]
        assert row['steps_checked'] is True
        assert row['received'] == row['written']
        assert row['steps']['distinct'] + row['lost'] == expected, (topic, row)
        assert row['steps']['first'] == 0 and row['steps']['last'] == expected - 1
    if counts['lost_total'] == 0:
        assert rec.returncode == 0, stderr
        again = {(m.topic, m.log_time_ns): m.data for m in bag_reader.read_messages(out)}
        first = {(m.topic, m.log_time_ns): m.data
                 for m in bag_reader.read_messages(long_recording)}
        assert again.keys() == first.keys()
        for key, data in first.items():
            assert same_payload(again[key], data), key
    else:
        assert rec.returncode == EXIT_LOST and 'recorder: LOST' in stderr
