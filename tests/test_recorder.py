"""The recorder node: every topic recorded as received, stamps as log times, kill durability."""

import json
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import threading

import pytest

from dualstage_bag import bag_reader
from graph_harness import spin_until
from paced_publisher import (durable_count, go_when_matched, read_sent, RECORDER,
                             recorder_env, recorder_matched, start_publisher, wait_durable)

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
N_PER_TOPIC = 40


def make_message(topic, i):
    """Return the i-th test message of `topic`: header stamp 1 s + i ms + a topic offset."""
    from dualstage_common import topics
    from dualstage_bag.recorder_node import message_class
    msg = message_class(topics.TOPIC_TYPES[topic])()
    offset = sorted(topics.TOPIC_TYPES).index(topic)  # distinct stamps across topics too
    msg.header.stamp.sec = 1 + i // 1000
    msg.header.stamp.nanosec = (i % 1000) * 1_000_000 + offset * 1000
    msg.header.frame_id = 'table'
    if hasattr(msg, 'step'):
        msg.step = i
    if topic == topics.COARSE_REF:
        msg.ys_bar_x_m = [0.001 * i] * 3
    if topic == topics.EVENTS:
        msg.kind = 2  # TARGET_REACHED: does not end the run
        msg.cause = f'event {i}'
    if topic == topics.ARRIVALS:  # every field set: the round trip shows each one decoded
        msg.target_index, msg.visit_index, msg.tick = 100 + i, i, 40 * i
        msg.beam_error_x_m, msg.beam_error_y_m = 1e-7 * i, -2e-7
        msg.reached = i % 2 == 0
    return msg


def stamp_ns(msg):
    """Return the header stamp of msg [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_header_stamp_decoding():
    """The 12-byte CDR prefix gives the stamp; anything else falls back (None)."""
    from rclpy.serialization import serialize_message

    from dualstage_common import topics
    from dualstage_bag.recorder_node import header_stamp_ns
    for topic in topics.TOPIC_TYPES:
        msg = make_message(topic, 1234)
        assert header_stamp_ns(serialize_message(msg)) == stamp_ns(msg)
    assert header_stamp_ns(b'\x00\x00\x00\x00' + struct.pack('>iI', 3, 5)) == 3_000_000_005
    assert header_stamp_ns(b'\x00\x01\x00\x00' + struct.pack('<iI', 3, 5)) == 3_000_000_005
    assert header_stamp_ns(b'\x00\x01\x00\x00\x01') is None  # too short
    assert header_stamp_ns(b'\x00\x02\x00\x00' + bytes(8)) is None  # parameter list CDR
    assert header_stamp_ns(b'\x00\x01\x00\x00' + struct.pack('<iI', -1, 0)) is None
    assert header_stamp_ns(b'\x00\x01\x00\x00' + struct.pack('<iI', 0, 10**9)) is None


def test_records_every_topic_with_stamps_as_log_times(tmp_path, ros_context):
    """N messages of each type in one executor -> the bag holds them all, log time = stamp."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import counts_path, message_class, RecorderNode

    out = tmp_path / 'run'
    recorder = RecorderNode(str(out), context=ros_context)
    talker = rclpy.create_node('talker', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    pubs = {t: talker.create_publisher(message_class(ty), t, qos_for(t))
            for t, ty in topics.TOPIC_TYPES.items()}
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()),
                      60.0), 'recorder did not match'
    sent = {t: [] for t in pubs}
    for i in range(N_PER_TOPIC):
        for topic, pub in pubs.items():
            msg = make_message(topic, i)
            pub.publish(msg)
            sent[topic].append(msg)
        executor.spin_once(timeout_sec=0)
    total = N_PER_TOPIC * len(pubs)
    assert spin_until(executor, lambda: sum(recorder.received.values()) >= total, 60.0)
    report = recorder.close()
    executor.shutdown()
    recorder.destroy_node()
    talker.destroy_node()

    assert report['received_total'] == report['written_total'] == total
    assert json.loads(counts_path(out).read_text()) == report
    summary = bag_reader.bag_summary(out)
    assert summary.complete and summary.profile == 'ros2'
    assert summary.counts == {t: N_PER_TOPIC for t in topics.TOPIC_TYPES}
    by_topic = {t: [] for t in pubs}
    for m in bag_reader.read_messages(out):
        by_topic[m.topic].append(m)
    for topic, messages in by_topic.items():
        assert [m.log_time_ns for m in messages] == [stamp_ns(s) for s in sent[topic]]
        cls = message_class(topics.TOPIC_TYPES[topic])
        assert [deserialize_message(m.data, cls) for m in messages] == sent[topic]
    # offered QoS = the project's QoS (bag format 9: policies by name); schemas with the
    # dependency sections named as the fields spell them (rosbag2 Jazzy, Foxglove)
    assert '- history: keep_last\n  depth: 200\n  reliability: reliable' in \
        summary.topics[topics.REF].offered_qos_profiles
    # /arrivals is volatile like every /dualstage topic (issue 16: transient-local reverted)
    assert '  depth: 100\n  reliability: reliable\n  durability: volatile' in \
        summary.topics[topics.ARRIVALS].offered_qos_profiles
    from mcap.reader import make_reader
    with open(bag_reader.resolve_mcap(out), 'rb') as stream:
        schemas = make_reader(stream).get_summary().schemas.values()
        assert all('MSG: std_msgs/Header\n' in s.data.decode() for s in schemas)
        assert not any('MSG: std_msgs/msg/' in s.data.decode() for s in schemas)
    # an independent reader decodes every message
    with AnyReader([out]) as reader:
        seen = {}
        arrivals = []
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            assert timestamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            seen[connection.topic] = seen.get(connection.topic, 0) + 1
            if connection.topic == topics.ARRIVALS:
                arrivals.append(msg)
    assert seen == {t: N_PER_TOPIC for t in topics.TOPIC_TYPES}
    # the arrivals decoded field by field, by rosbags and by mcap_ros2 (the stored schema)

    def fields(m):
        return (m.run_id, m.target_index, m.visit_index, m.tick, m.beam_error_x_m,
                m.beam_error_y_m, bool(m.reached))
    expected = [fields(m) for m in sent[topics.ARRIVALS]]
    assert [fields(m) for m in arrivals] == expected
    assert [fields(m.message) for m in bag_reader.decode(out, [topics.ARRIVALS])] == expected


def test_stop_on_finished_after_the_grace_period(tmp_path, ros_context):
    """A FINISHED event sets `done` once the grace period has passed, not before."""
    # The grace period runs on the recorder's `monotonic`, simulated here: a loaded machine
    # cannot stretch or shrink it.
    now = [100.0]
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import message_class, RecorderNode

    recorder = RecorderNode(str(tmp_path / 'run'), stop_on_finished=True, grace_s=0.3,
                            monotonic=lambda: now[0], context=ros_context)
    talker = rclpy.create_node('talker', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    pub = talker.create_publisher(message_class(topics.TOPIC_TYPES[topics.EVENTS]),
                                  topics.EVENTS, qos_for(topics.EVENTS))
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 60.0)
    event = make_message(topics.EVENTS, 0)
    pub.publish(event)
    assert spin_until(executor, lambda: recorder.received[topics.EVENTS] == 1, 60.0)
    assert not recorder.done and recorder.finished_kind is None
    event.kind = 3  # FINISHED
    pub.publish(event)
    assert spin_until(executor, lambda: recorder.finished_kind == 3, 60.0)
    assert not recorder.done
    now[0] += 0.299
    assert not recorder.done
    now[0] += 0.002
    assert recorder.done
    assert recorder.close()['finished'] == 'FINISHED'
    executor.shutdown()
    recorder.destroy_node()
    talker.destroy_node()


def test_only_its_runs_messages_are_recorded_status_and_end_note(tmp_path, ros_context):
    """
    --run-id: another run's messages are counted as foreign, never written; the status file
    follows the run (sim time, targets, end); an end note becomes the bag's last event.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import message_class, RecorderNode

    out, status_file, note = tmp_path / 'run', tmp_path / 'status.json', tmp_path / 'note.json'
    recorder = RecorderNode(str(out), run_id='run_a-1', status_file=str(status_file),
                            end_note=str(note), context=ros_context)
    assert json.loads(status_file.read_text())['ready']     # written at once: ready
    talker = rclpy.create_node('talker', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    pubs = {t: talker.create_publisher(message_class(ty), t, qos_for(t))
            for t, ty in topics.TOPIC_TYPES.items()}
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()),
                      10.0), 'recorder did not match'
    for i in range(N_PER_TOPIC):
        for topic, pub in pubs.items():
            for run_id in ('run_a-1', 'run_b-2'):
                msg = make_message(topic, i)
                msg.run_id = run_id
                pub.publish(msg)
        executor.spin_once(timeout_sec=0)
    total = N_PER_TOPIC * len(topics.TOPIC_TYPES)
    assert spin_until(executor, lambda: sum(recorder.foreign.values()) >= total and
                      sum(recorder.received.values()) >= total, 10.0)
    assert spin_until(executor, lambda: json.loads(status_file.read_text())['matched'][
        topics.STATE] == 1 and json.loads(status_file.read_text())['targets_reached'] ==
        N_PER_TOPIC, 5.0)
    status = json.loads(status_file.read_text())
    assert status['received'] == {t: N_PER_TOPIC for t in topics.TOPIC_TYPES}
    assert status['foreign'] == {t: N_PER_TOPIC for t in topics.TOPIC_TYPES}
    assert status['sim_time_s'] == pytest.approx(stamp_ns(make_message(
        topics.STATE, N_PER_TOPIC - 1)) * 1e-9)
    assert status['end'] is None
    note.write_text(json.dumps({'cause': 'sim killed by SIGKILL', 'step': 3}))
    report = recorder.close()
    executor.shutdown()
    recorder.destroy_node()
    talker.destroy_node()
    assert report['complete'] and report['finished'] == 'ABORTED'
    assert report['topics'][topics.STATE]['foreign'] == N_PER_TOPIC
    assert json.loads(status_file.read_text())['end']['cause'] == 'sim killed by SIGKILL'
    decoded = list(bag_reader.decode(out))
    assert {m.message.run_id for m in decoded} == {'run_a-1'}
    assert len(decoded) == total + 1
    last = decoded[-1]   # in log-time order: 1 ns after the newest message recorded
    assert last.topic == topics.EVENTS and last.message.kind == 6 and \
        last.message.cause == 'sim killed by SIGKILL' and last.message.step == 3
    assert last.log_time_ns == max(m.log_time_ns for m in decoded[:-1]) + 1


def test_undecodable_stamp_falls_back_to_the_last_stamp(tmp_path, ros_context):
    """A negative stamp is refused; the message is kept with the last good stamp."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_bag.recorder_node import message_class, RecorderNode

    recorder = RecorderNode(str(tmp_path / 'run'), context=ros_context)
    talker = rclpy.create_node('talker', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    pub = talker.create_publisher(message_class(topics.TOPIC_TYPES[topics.STATE]),
                                  topics.STATE, qos_for(topics.STATE))
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 60.0)
    good, bad = make_message(topics.STATE, 7), make_message(topics.STATE, 8)
    bad.header.stamp.sec = -1
    pub.publish(good)
    pub.publish(bad)
    assert spin_until(executor, lambda: recorder.received[topics.STATE] == 2, 60.0)
    report = recorder.close()
    assert report['topics'][topics.STATE]['stamp_fallbacks'] == 1
    times = [m.log_time_ns for m in bag_reader.read_messages(tmp_path / 'run')]
    assert times == [stamp_ns(good), stamp_ns(good)]
    executor.shutdown()
    recorder.destroy_node()
    talker.destroy_node()


EXECUTORS = ('single', 'events')


@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize('executor_kind', EXECUTORS)
def test_records_a_4000_messages_per_second_stream_or_counts_what_it_lost(tmp_path, ros_context,
                                                                         executor_kind):
    """
    Either executor, publisher in another process, 4000 msgs/s for 2 s.

    Correctness, not speed (the speed is bench/recorder.py's): every message sent is either
    written or counted lost, per topic, exactly; on an idle machine nothing is lost.
    """
    from dualstage_common import topics
    from dualstage_bag.recorder_node import make_executor, RecorderNode

    recorder = RecorderNode(str(tmp_path / 'run'), context=ros_context)
    executor = make_executor(executor_kind, ros_context)
    executor.add_node(recorder)
    proc = start_publisher(4000, 2.0)
    names = (topics.STATE, topics.REF, topics.FINE_CMD)
    subs = [recorder.subs[list(topics.TOPIC_TYPES).index(t)] for t in names]
    try:
        go_when_matched(proc, lambda: spin_until(
            executor, lambda: all(sub.get_publisher_count() for sub in subs), 0.05))
        # spin while the publisher runs; its first line comes at the end of the paced phase
        lines = []
        reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()),
                                  daemon=True)
        reader.start()
        assert spin_until(executor, lambda: bool(lines), 120.0), 'publisher did not finish'
        assert lines[0].startswith('sent'), lines
        sent = int(lines[0].split()[1])
        per_topic = sent // len(names)
        # done when the last step of every topic is in (the publisher keeps everything
        # until acknowledged, so the last ones always arrive), by progress
        assert spin_until(executor, lambda: all(recorder.steps[t].last == per_topic - 1
                                                for t in names), 120.0)
        report = recorder.close()
    finally:
        proc.kill()
        proc.wait()
        executor.shutdown()
        recorder.destroy_node()
    assert sent == 7998
    for topic in names:
        row = report['topics'][topic]
        assert row['received'] == row['written']
        assert row['steps']['distinct'] + row['lost'] == per_topic, (topic, row)
        assert row['steps']['first'] == 0 and row['steps']['duplicates'] == 0
    assert report['lossless'] == (report['lost_total'] == 0)
    assert bag_reader.bag_summary(tmp_path / 'run').message_count == report['written_total']


@pytest.mark.process
def test_lost_steps_are_reported_in_the_table_counts_and_exit_status(tmp_path):
    """A stream with steps missing upstream: LOST line, lost column, counts.json, exit 3."""
    from dualstage_common import topics
    from dualstage_bag.recorder_node import counts_path, EXIT_LOST
    out = tmp_path / 'run'
    rec = subprocess.Popen([*RECORDER, '--out', str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=recorder_env(), cwd=tmp_path)
    proc = start_publisher(1500, 0.2, skip=25)   # 100 steps per topic, 4 of them not sent
    try:
        go_when_matched(proc, recorder_matched(rec))
        sent = read_sent(proc)
        wait_durable(out, sent, rec)
        rec.send_signal(signal.SIGTERM)
        stdout, stderr = rec.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert sent == 3 * 96
    assert rec.returncode == EXIT_LOST, stdout + stderr
    counts = json.loads(counts_path(out).read_text())
    # state and ref are always judged (their publishers publish every step); the commands
    # only with --check-commands (lockstep): fine_cmd's gaps are listed but not counted
    assert counts['lost_total'] == 2 * 3 and not counts['lossless']
    for topic in (topics.STATE, topics.REF, topics.FINE_CMD):
        row = counts['topics'][topic]
        assert row['received'] == row['written'] == 96
        assert row['steps']['missing_ranges'] == [[24, 24], [49, 49], [74, 74]]  # 99: the end
        assert row['steps']['missing'] == 3
    assert counts['topics'][topics.STATE]['lost'] == counts['topics'][topics.REF]['lost'] == 3
    assert counts['topics'][topics.FINE_CMD]['steps_checked'] is False
    assert counts['topics'][topics.FINE_CMD]['lost'] == 0
    assert f'{topics.STATE}: 3 (steps 24, 49, 74)' in stderr
    assert 'recorder: LOST' in stderr
    lost_column = [line for line in stdout.splitlines() if line.startswith(topics.STATE)]
    assert lost_column and lost_column[0].split()[-1] == '3'


@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize('executor_kind', EXECUTORS)
def test_sigkilled_recorder_leaves_a_readable_file_up_to_the_last_flush(tmp_path,
                                                                        executor_kind):
    """
    A SIGKILL loses only what was not flushed yet; the rest reads back.

    Phase 1 (1500 messages) is made durable first (metadata.yaml says so: by progress, not
    by a pause a loaded machine could outlast), so it must be complete; the burst right
    before the kill may be lost in part.
    """
    from rclpy.serialization import deserialize_message

    from dualstage_common import topics
    from dualstage_bag.recorder_node import message_class
    out = tmp_path / 'run'
    env = recorder_env()
    params, pattern = ROOT / 'config' / 'default.yaml', ROOT / 'config' / 'patterns' / 'grid.csv'
    rec = subprocess.Popen([*RECORDER, '--out', str(out), '--executor', executor_kind,
                            '--params', str(params), '--pattern', str(pattern)],
                           stdout=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    proc = start_publisher(1500, 1.0, burst=300)
    try:
        go_when_matched(proc, recorder_matched(rec))
        phase1 = read_sent(proc)
        wait_durable(out, phase1, rec)
        proc.stdin.write('burst\n')
        proc.stdin.flush()
        total = read_sent(proc)
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        proc.kill()
        proc.wait()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        rec.stdout.close()
    assert rec.returncode == -signal.SIGKILL
    report = bag_reader.ReadReport()
    messages = list(bag_reader.read_messages(out, report=report))
    assert not report.complete
    print(f'kill: {total} sent, {len(messages)} recovered, {total - len(messages)} lost')
    assert phase1 <= len(messages) <= total
    for topic in (topics.STATE, topics.REF, topics.FINE_CMD):
        cls = message_class(topics.TOPIC_TYPES[topic])
        steps = [deserialize_message(m.data, cls).step for m in messages if m.topic == topic]
        assert steps == list(range(len(steps))) and len(steps) >= phase1 // 3
    # the run's files, attached before the first chunk, survive the kill
    assert bag_reader.attachments(out) == {'params.yaml': params.read_bytes(),
                                           'pattern.csv': pattern.read_bytes()}
    # metadata.yaml describes what is durable; repair makes it complete for any reader
    assert bag_reader.repair(out).messages == len(messages)
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == len(messages)


@pytest.mark.process
def test_clean_sigterm_and_sigint_lose_nothing(tmp_path):
    """SIGTERM (and SIGINT) close the recording: complete file, counts printed and saved."""
    from dualstage_bag.recorder_node import counts_path
    env = recorder_env()
    for sig in (signal.SIGTERM, signal.SIGINT):
        out = tmp_path / f'run_{sig.name}'
        rec = subprocess.Popen([*RECORDER, '--out', str(out)], stdout=subprocess.PIPE,
                               text=True, env=env, cwd=tmp_path)
        proc = start_publisher(1000, 0.3)
        try:
            go_when_matched(proc, recorder_matched(rec))
            sent = read_sent(proc)
            wait_durable(out, sent, rec)  # the recorder has them all
            rec.send_signal(sig)
            stdout, _ = rec.communicate(timeout=10)
        finally:
            proc.kill()
            proc.wait()
            if rec.poll() is None:
                rec.kill()
                rec.wait()
        assert rec.returncode == 0, stdout
        assert f'stopping (signal {sig.name})' in stdout
        assert f'total {sent:>{33 - len("total")}} {sent:>9}' in stdout
        counts = json.loads(counts_path(out).read_text())
        assert counts['written_total'] == counts['received_total'] == sent
        summary = bag_reader.bag_summary(out)
        assert summary.complete and summary.message_count == sent


@pytest.mark.process
@pytest.mark.slow
def test_sigkill_under_continuous_traffic_keeps_what_was_flushed(tmp_path):
    """
    Killed while 1500 msgs/s flow: every message the metadata called durable reads back.

    How much a kill loses in wall time (at most FLUSH_PERIOD_S + TIMER_PERIOD_S of traffic)
    depends on the machine's speed: bench/recorder.py measures it. Here: what was flushed
    before the kill survives it, as a gap-free prefix of every topic.
    """
    from rclpy.serialization import deserialize_message

    from dualstage_common import topics
    from dualstage_bag.recorder_node import message_class
    out = tmp_path / 'run'
    rec = subprocess.Popen([*RECORDER, '--out', str(out)], stdout=subprocess.PIPE, text=True,
                           env=recorder_env(), cwd=tmp_path)
    proc = start_publisher(1500, 2.0)
    try:
        go_when_matched(proc, recorder_matched(rec))
        wait_durable(out, 1, rec)          # traffic flows and a flush happened
        durable = durable_count(out)
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
        sent = read_sent(proc)
    finally:
        proc.kill()
        proc.wait()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        rec.stdout.close()
    messages = list(bag_reader.read_messages(out))
    print(f'kill under traffic: {sent} sent, {durable} durable at the kill, '
          f'{len(messages)} recovered')
    assert durable <= len(messages) <= sent
    for topic in (topics.STATE, topics.REF, topics.FINE_CMD):
        cls = message_class(topics.TOPIC_TYPES[topic])
        steps = [deserialize_message(m.data, cls).step for m in messages if m.topic == topic]
        assert steps == list(range(len(steps)))


def test_a_full_disk_stops_the_recorder_with_an_error_and_a_repairable_bag(tmp_path):
    """
    Writes fail (a file size limit stands in for a full disk: EFBIG like ENOSPC): the
    recorder stops at once with exit EXIT_WRITE_FAILED (3) and says so; the bag's complete
    chunks are readable
    after reindex, as bringup runs it.
    """
    import resource
    out = tmp_path / 'run'
    limit = 256 * 1024

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    rec = subprocess.Popen([*RECORDER, '--out', str(out), '--compression', 'none'],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           env=recorder_env(), cwd=tmp_path, preexec_fn=small_disk)
    proc = start_publisher(3000, 2.0)
    try:
        go_when_matched(proc, recorder_matched(rec))
        stdout, _ = rec.communicate(timeout=300)   # it ends by itself
    finally:
        proc.kill()
        proc.wait()
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    from dualstage_bag.recorder_node import EXIT_WRITE_FAILED
    assert rec.returncode == EXIT_WRITE_FAILED, stdout
    assert 'recording stopped: cannot write' in stdout and 'stopping (write error' in stdout, \
        stdout
    assert 'complete chunks' in stdout, stdout     # what the cut bag holds
    assert stdout.count('recording stopped: cannot write') == 1   # once, not per message
    report = bag_reader.repair(out)
    assert report.messages > 0
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == report.messages
