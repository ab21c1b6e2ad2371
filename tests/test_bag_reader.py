"""Tests of the recording reader: truncated files, summary, decoding, replay schedule."""

import pytest

from dualstage_bag import bag_reader
from dualstage_bag.bag_reader import (bag_summary, BagMessage, format_bag_info, read_messages,
                                      ReadReport, repair, replay_schedule, resolve_mcap,
                                      write_metadata_yaml)
from dualstage_bag.bag_writer import BagWriter

MSGS = {
    'builtin_interfaces/Time': 'int32 sec\nuint32 nanosec\n',
    'std_msgs/Header': 'builtin_interfaces/Time stamp\nstring frame_id\n',
    'demo_msgs/Stamped': 'std_msgs/Header header\nfloat64[] values\nint32 k\n',
}
STAMPED = 'demo_msgs/msg/Stamped'


@pytest.fixture
def prefix(tmp_path):
    """Return an install prefix with demo_msgs/Stamped and its dependencies."""
    root = tmp_path / 'install'
    for name, text in MSGS.items():
        package, type_name = name.split('/')
        path = root / 'share' / package / 'msg' / f'{type_name}.msg'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(root)


def stamped_cdr(prefix, k, t_ns):
    """Return the CDR bytes of a Stamped message (mcap_ros2's dynamic encoder)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from dualstage_bag.msg_definitions import full_definition
    enc = serialize_dynamic(STAMPED, full_definition(STAMPED, [prefix]))[STAMPED]
    return enc({'header': {'stamp': {'sec': t_ns // 10**9, 'nanosec': t_ns % 10**9},
                           'frame_id': ''}, 'values': [0.5] * (k % 5), 'k': k})


@pytest.fixture
def recording(tmp_path, prefix):
    """Return a closed single-file recording: /fast every 1 ms, /slow every 10 ms, 0.5 s."""
    path = tmp_path / 'rec.mcap'
    with BagWriter(path, search_paths=[prefix], chunk_size=2048) as writer:
        writer.add_topic('/fast', STAMPED)
        writer.add_topic('/slow', STAMPED)
        for i in range(500):
            t_ns = 1_000_000_000 + i * 1_000_000
            writer.write('/fast', stamped_cdr(prefix, i, t_ns), t_ns)
            if i % 10 == 0:
                writer.write('/slow', stamped_cdr(prefix, i, t_ns), t_ns)
    return path


def chunk_ends_and_counts(path):
    """Return [(end offset of chunk record, messages in it)] from the complete file."""
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk, StreamReader

    out = []
    with open(path, 'rb') as stream:
        reader = StreamReader(stream, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk):
                count = sum(1 for r in breakup_chunk(record)
                            if type(r).__name__ == 'Message')
                out.append((stream.tell(), count))
    return out


def test_complete_file_reads_in_log_time_order(recording):
    report = ReadReport()
    messages = list(read_messages(recording, report=report))
    assert report.complete and report.messages == len(messages) == 550
    assert all(isinstance(m, BagMessage) and m.msgtype == STAMPED for m in messages)
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times)
    slow = list(read_messages(recording, topics=['/slow']))
    assert [m.log_time_ns for m in slow] == [10**9 + i * 10**7 for i in range(50)]


def test_truncated_file_recovers_every_complete_chunk(tmp_path, recording):
    data = recording.read_bytes()
    chunks = chunk_ends_and_counts(recording)
    assert len(chunks) > 5
    cuts = sorted({8, 20, 100} | {end for end, _ in chunks} | {end - 1 for end, _ in chunks}
                  | set(range(0, len(data), 997)) | {len(data) - 1})
    cut_path = tmp_path / 'cut.mcap'
    previous = 0
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        report = ReadReport()
        messages = list(read_messages(cut_path, report=report))
        expected = sum(n for end, n in chunks if end <= cut)
        assert not report.complete and report.messages == len(messages) == expected, cut
        assert len(messages) >= previous
        previous = len(messages)
        # recovered messages are exactly the first ones written
        assert [m.log_time_ns for m in messages if m.topic == '/fast'] == [
            10**9 + i * 10**6 for i in range(sum(m.topic == '/fast' for m in messages))]
    assert previous == 550


def test_truncated_summary_and_info(tmp_path, recording):
    data = recording.read_bytes()
    cut_path = tmp_path / 'cut.mcap'
    cut_path.write_bytes(data[:len(data) // 2])
    summary = bag_summary(cut_path)
    assert not summary.complete and summary.profile == 'ros2'
    assert 0 < summary.message_count < 550
    assert summary.message_count == sum(summary.counts.values())
    assert '(truncated: no summary)' in format_bag_info(summary)


def test_summary_like_ros2_bag_info(recording):
    summary = bag_summary(recording)
    assert summary.complete and summary.profile == 'ros2' and summary.ros_distro == 'jazzy'
    assert summary.counts == {'/fast': 500, '/slow': 50}
    assert summary.types == {'/fast': STAMPED, '/slow': STAMPED}
    assert summary.start_ns == 10**9 and summary.end_ns == 10**9 + 499 * 10**6
    assert summary.duration_ns == 499 * 10**6
    assert summary.compression == ('zstd',) and summary.chunk_count > 5
    text = format_bag_info(summary)
    assert 'Duration:          0.499000000s' in text
    assert 'Messages:          550' in text
    assert ('Topic information: Topic: /fast | Type: demo_msgs/msg/Stamped | Count: 500 | '
            'Serialization Format: cdr') in text
    assert 'Start:             Jan 01 1970 00:00:01.000000000 (1.000000000)' in text


def test_decode(recording):
    decoded = list(bag_reader.decode(recording, topics=['/slow']))
    assert [d.message.k for d in decoded] == list(range(0, 500, 10))
    assert decoded[3].message.header.stamp.nanosec == 30_000_000
    fast = list(bag_reader.decode(recording, topics=['/fast']))
    assert list(fast[13].message.values) == [0.5] * 3


def test_single_file_to_bag_directory_for_rosbags(recording):
    from rosbags.highlevel import AnyReader

    meta = write_metadata_yaml(recording)
    assert meta == recording.parent / 'metadata.yaml'
    with AnyReader([recording.parent]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/fast': 500, '/slow': 50}
        assert sum(1 for _ in reader.messages()) == 550


def test_repair_single_file(tmp_path, recording):
    cut_path = tmp_path / 'cut.mcap'
    cut_path.write_bytes(recording.read_bytes()[:len(recording.read_bytes()) * 2 // 3])
    before = [tuple(m) for m in read_messages(cut_path)]
    report = repair(cut_path, keep_original=False)
    assert not report.complete and report.messages == len(before)
    assert not (tmp_path / 'cut.mcap.truncated').exists()
    summary = bag_summary(cut_path)
    assert summary.complete and summary.message_count == len(before)
    assert sorted(tuple(m) for m in read_messages(cut_path)) == sorted(before)
    assert repair(cut_path).complete  # a complete file is left alone


def test_resolve_mcap(tmp_path, recording):
    assert resolve_mcap(recording) == recording
    assert resolve_mcap(recording.parent) == recording
    with pytest.raises(FileNotFoundError):
        resolve_mcap(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(FileNotFoundError, match='found 0'):
        resolve_mcap(tmp_path / 'empty')


def msgs(times_ms, topic='/a'):
    return [BagMessage(topic, 'x/msg/Y', t * 1_000_000, b'%d' % t) for t in times_ms]


def test_replay_schedule_rate_and_order():
    items = list(replay_schedule(msgs([100, 110, 130, 130, 160]), rate=2.0))
    assert [round(i.wall_offset_s, 9) for i in items] == [0.0, 0.005, 0.015, 0.015, 0.03]
    assert [round(i.wall_delay_s, 9) for i in items] == [0.0, 0.005, 0.01, 0.0, 0.015]
    assert [i.data for i in items] == [b'100', b'110', b'130', b'130', b'160']
    assert items[2].log_time_ns == 130_000_000


def test_replay_schedule_offset_filter_and_out_of_order():
    recorded = msgs([0, 10, 20, 30]) + msgs([35], '/b') + msgs([25, 40])
    items = list(replay_schedule(recorded, start_offset_s=0.015, topics=['/a']))
    assert [i.log_time_ns // 1_000_000 for i in items] == [20, 30, 25, 40]
    assert [round(i.wall_offset_s, 9) for i in items] == [0.005, 0.015, 0.015, 0.025]
    assert all(i.wall_delay_s >= 0 for i in items)
    assert list(replay_schedule([], rate=1.0)) == []
    # offsets are measured from the recording's first message, even a filtered-out one
    items = list(replay_schedule(msgs([0], '/b') + msgs([50]), topics=['/a']))
    assert items[0].wall_offset_s == pytest.approx(0.05)


@pytest.mark.parametrize('kwargs', [{'rate': 0.0}, {'rate': -1.0}, {'start_offset_s': -1.0}])
def test_replay_schedule_refuses(kwargs):
    with pytest.raises(ValueError):
        list(replay_schedule(msgs([0]), **kwargs))


def test_replay_schedule_from_a_recording(recording):
    items = list(replay_schedule(read_messages(recording), rate=10.0, topics=['/slow']))
    assert len(items) == 50
    assert items[-1].wall_offset_s == pytest.approx(0.049)


@pytest.mark.parametrize('bad', ['fifo', 'bomb', 'binary', 'not a mapping'])
def test_a_broken_metadata_yaml_does_not_stop_finding_the_recording(tmp_path, recording, bad):
    import os
    folder = tmp_path / 'bag'
    folder.mkdir()
    target = folder / 'bag_0.mcap'
    os.replace(recording, target)
    meta = folder / 'metadata.yaml'
    if bad == 'fifo':
        os.mkfifo(meta)  # would block a plain open() for ever
    elif bad == 'bomb':
        meta.write_text('a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n' + ''.join(
            f'{c}: &{c} [{", ".join(["*" + p] * 9)}]\n' for p, c in zip('abcdefgh', 'bcdefghi')))
    elif bad == 'binary':
        meta.write_bytes(bytes(range(256)))
    else:
        meta.write_text('- 1\n- 2\n')
    assert resolve_mcap(folder) == target
    assert bag_summary(folder).message_count == 550
