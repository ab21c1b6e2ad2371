"""Tests of the rosbag2-compatible MCAP writer (read back with mcap, mcap_ros2 and rosbags)."""

import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import textwrap

import pytest
import yaml

from dualstage_bag import bag_reader
from dualstage_bag.bag_writer import BagWriter, LIBRARY
from dualstage_bag.msg_definitions import full_definition
from dualstage_bag.qos_profiles import Durability, QosProfile, Reliability

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = (
    '# Sample message for the bag tests.\n'
    'uint8 MODE_IDLE=0    # constant\n'
    'uint8 MODE_RUN=1\n'
    'std_msgs/Header header  # stamp: sim time of the sample\n'
    'uint64 step\n'
    'uint8 mode\n'
    'float64[2] position_m   # [m]\n'
    'float64[] values\n'
    'string<=16 label\n'
    'Inner[<=3] inners\n'
    'demo_msgs/Inner last\n'
)
MSGS = {
    'builtin_interfaces/Time': 'int32 sec\nuint32 nanosec\n',
    'std_msgs/Header': 'builtin_interfaces/Time stamp\nstring frame_id\n',
    'demo_msgs/Inner': 'int32 a\nbuiltin_interfaces/Time t\n',
    'demo_msgs/Sample': SAMPLE,
}
SAMPLE_T = 'demo_msgs/msg/Sample'
INNER_T = 'demo_msgs/msg/Inner'


@pytest.fixture
def prefix(tmp_path):
    """Return an install prefix holding the test messages under share/."""
    root = tmp_path / 'install'
    for name, text in MSGS.items():
        package, type_name = name.split('/')
        path = root / 'share' / package / 'msg' / f'{type_name}.msg'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(root)


def encoder(prefix, type_name):
    """Return the CDR encoder of a message type: dict in, bytes out (mcap_ros2)."""
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(type_name, full_definition(type_name, [prefix]))[type_name]


def sample(i):
    """Return the i-th Sample message as a dict; its stamp is i ms."""
    stamp = {'sec': i // 1000, 'nanosec': (i % 1000) * 1_000_000}
    return {
        'header': {'stamp': stamp, 'frame_id': 'table'},
        'step': i, 'mode': i % 2, 'position_m': [i * 1e-3, -i * 1e-3],
        'values': [float(k) for k in range(i % 4)], 'label': f'n{i}',
        'inners': [{'a': k, 't': stamp} for k in range(i % 4)],
        'last': {'a': -i, 't': stamp},
    }


def write_demo_bag(path, prefix, n=300, **kwargs):
    """Write /demo/a and /demo/b (Sample, alternating) and /demo/inner; return the writer."""
    enc = encoder(prefix, SAMPLE_T)
    writer = BagWriter(path, search_paths=[prefix], **kwargs)
    writer.add_topic('/demo/a', SAMPLE_T, qos=QosProfile(depth=100))
    writer.add_topic('/demo/b', SAMPLE_T, qos=QosProfile(
        depth=1, reliability=Reliability.BEST_EFFORT, durability=Durability.TRANSIENT_LOCAL))
    writer.add_topic('/demo/inner', INNER_T)
    inner = encoder(prefix, INNER_T)
    for i in range(n):
        writer.write('/demo/a' if i % 2 == 0 else '/demo/b', enc(sample(i)), i * 1_000_000)
        if i % 10 == 0:
            writer.write('/demo/inner', inner({'a': i, 't': {'sec': 0, 'nanosec': 0}}),
                         i * 1_000_000)
    return writer


def test_mcap_reader_sees_rosbag2_layout(tmp_path, prefix):
    from mcap.reader import make_reader

    writer = write_demo_bag(tmp_path / 'run', prefix, chunk_size=4096)
    counts = writer.close()
    assert counts == {'/demo/a': 150, '/demo/b': 150, '/demo/inner': 30}
    assert sorted(os.listdir(tmp_path / 'run')) == ['metadata.yaml', 'run_0.mcap']
    with open(tmp_path / 'run' / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        assert header.profile == 'ros2' and header.library == LIBRARY
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {SAMPLE_T, INNER_T}  # one schema shared by /demo/a and /demo/b
        for name, schema in schemas.items():
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == full_definition(name, [prefix])
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(counts)
        for topic, channel in channels.items():
            assert channel.message_encoding == 'cdr'
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert isinstance(qos, list) and len(qos) == 1
            # bag format 9: policies by name (Jazzy)
            assert (qos[0]['history'], qos[0]['liveliness']) == ('keep_last', 'automatic')
            assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert yaml.safe_load(channels['/demo/b'].metadata['offered_qos_profiles'])[0][
            'reliability'] == 'best_effort'
        assert yaml.safe_load(channels['/demo/a'].metadata['offered_qos_profiles'])[0][
            'reliability'] == 'reliable'
        stats = summary.statistics
        assert stats.message_count == 330
        assert stats.message_start_time == 0 and stats.message_end_time == 299_000_000
        assert {channels[t].id: n for t, n in counts.items()} == dict(
            stats.channel_message_counts)
        assert stats.chunk_count == len(summary.chunk_indexes) > 1
        assert all(ci.compression == 'zstd' and ci.message_index_offsets
                   for ci in summary.chunk_indexes)
        assert [m.name for m in reader.iter_metadata()] == ['rosbag2']
        meta = yaml.safe_load(next(iter(reader.iter_metadata())).metadata['serialized_metadata'])
        assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
        assert meta['message_count'] == 330 and meta['ros_distro'] == 'jazzy'
        assert {t['topic_metadata']['name']: t['message_count']
                for t in meta['topics_with_message_count']} == counts
        # version 9: offered_qos_profiles is a YAML list in the metadata, not a string
        for entry in meta['topics_with_message_count']:
            qos = entry['topic_metadata']['offered_qos_profiles']
            assert isinstance(qos, list) and qos[0]['history'] == 'keep_last'
        on_disk = yaml.safe_load((tmp_path / 'run' / 'metadata.yaml').read_text())
        assert on_disk == {'rosbag2_bagfile_information': meta}
        stream.seek(0)
        seq = {}
        last = -1
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=True):
            assert message.publish_time == message.log_time >= last
            last = message.log_time
            seq[channel.topic] = seq.get(channel.topic, 0) + 1
            assert message.sequence == seq[channel.topic]


def test_rosbags_decodes_the_bag_directory(tmp_path, prefix):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability

    write_demo_bag(tmp_path / 'run', prefix, n=200).close()
    with AnyReader([tmp_path / 'run']) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in topics.items()} == {
            '/demo/a': SAMPLE_T, '/demo/b': SAMPLE_T, '/demo/inner': INNER_T}
        assert {t: c.msgcount for t, c in topics.items()} == {
            '/demo/a': 100, '/demo/b': 100, '/demo/inner': 20}
        assert topics['/demo/b'].ext.offered_qos_profiles[0].reliability == \
            QosReliability.BEST_EFFORT
        # rosbags maps a policy it cannot read to UNKNOWN silently: check it read them all
        qos_a = topics['/demo/a'].ext.offered_qos_profiles[0]
        assert (qos_a.history, qos_a.depth, qos_a.reliability, qos_a.durability) == (
            QosHistory.KEEP_LAST, 100, QosReliability.RELIABLE, QosDurability.VOLATILE)
        seen = 0
        for connection, timestamp, raw in reader.messages(
                connections=[topics['/demo/a'], topics['/demo/b']]):
            msg = reader.deserialize(raw, connection.msgtype)
            i = msg.step
            assert timestamp == i * 1_000_000
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == timestamp
            assert msg.header.frame_id == 'table' and msg.label == f'n{i}'
            assert list(msg.position_m) == [i * 1e-3, -i * 1e-3]
            assert list(msg.values) == [float(k) for k in range(i % 4)]
            assert [x.a for x in msg.inners] == list(range(i % 4)) and msg.last.a == -i
            assert connection.topic == ('/demo/a' if i % 2 == 0 else '/demo/b')
            seen += 1
        assert seen == 200


def test_version_8_bag_for_old_readers(tmp_path, prefix):
    # a version-8 bag (integer QoS enums, QoS as a YAML string) as Iron wrote them
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosReliability

    write_demo_bag(tmp_path / 'old', prefix, n=40, bag_format_version=8).close()
    meta = yaml.safe_load((tmp_path / 'old' / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']
    assert meta['version'] == 8
    qos_text = meta['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert isinstance(qos_text, str) and qos_text.startswith('- history: 1\n')
    with open(tmp_path / 'old' / 'old_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        record = yaml.safe_load(next(iter(reader.iter_metadata())).metadata[
            'serialized_metadata'])
        assert record == meta
    with AnyReader([tmp_path / 'old']) as reader:
        b = next(c for c in reader.connections if c.topic == '/demo/b')
        assert b.ext.offered_qos_profiles[0].reliability == QosReliability.BEST_EFFORT
    with pytest.raises(ValueError, match='bag format version'):
        BagWriter(tmp_path / 'new', bag_format_version=10)


def test_mcap_ros2_decodes_the_file(tmp_path, prefix):
    write_demo_bag(tmp_path / 'run.mcap', prefix, n=40).close()
    assert not (tmp_path / 'metadata.yaml').exists()  # a single-file recording is just that
    decoded = [d for d in bag_reader.decode(tmp_path / 'run.mcap') if d.msgtype == SAMPLE_T]
    assert [d.message.step for d in decoded] == list(range(40))
    assert decoded[7].message.inners[2].a == 2 and decoded[7].message.label == 'n7'


def test_hand_built_cdr_payload(tmp_path, prefix):
    from rosbags.highlevel import AnyReader

    payload = b'\x00\x01\x00\x00' + struct.pack('<iiI', -5, 3, 7)  # CDR LE: a, t.sec, t.ns
    assert encoder(prefix, INNER_T)({'a': -5, 't': {'sec': 3, 'nanosec': 7}}) == payload
    with BagWriter(tmp_path / 'bag', search_paths=[prefix]) as writer:
        writer.add_topic('/x', 'demo_msgs/Inner')
        writer.write('/x', payload, 3_000_000_007)
    with AnyReader([tmp_path / 'bag']) as reader:
        ((connection, timestamp, raw),) = list(reader.messages())
        msg = reader.deserialize(raw, connection.msgtype)
    assert (timestamp, msg.a, msg.t.sec, msg.t.nanosec) == (3_000_000_007, -5, 3, 7)


@pytest.mark.parametrize('compression', ['none', 'lz4', 'zstd'])
def test_every_compression_reads_back(tmp_path, prefix, compression):
    from rosbags.highlevel import AnyReader

    write_demo_bag(tmp_path / 'bag', prefix, n=50, compression=compression,
                   chunk_size=1024).close()
    summary = bag_reader.bag_summary(tmp_path / 'bag')
    assert summary.compression == ({'none': ''}.get(compression, compression),)
    with AnyReader([tmp_path / 'bag']) as reader:
        assert sum(1 for _ in reader.messages()) == 55


def test_mcap_writer_has_the_chunk_flush_hook():
    from mcap.writer import Writer

    # BagWriter closes chunks itself through this private method of mcap 1.x (pinned);
    # without it chunks close only by size and a killed recorder loses more.
    assert callable(getattr(Writer, '_Writer__finalize_chunk', None))


def test_close_returns_counts_and_is_idempotent(tmp_path, prefix):
    writer = write_demo_bag(tmp_path / 'bag', prefix, n=10, flush_period_s=3600.0)
    assert writer.metadata()['message_count'] == 11
    assert writer.metadata(durable_only=True)['message_count'] == 0
    assert writer.counts == {'/demo/a': 5, '/demo/b': 5, '/demo/inner': 1}
    assert writer.close() == writer.close() == writer.counts
    assert writer.closed
    with pytest.raises(ValueError, match='closed'):
        writer.write('/demo/a', b'', 0)


def test_context_manager_closes_on_error(tmp_path, prefix):
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / 'bag', search_paths=[prefix]) as writer:
            writer.add_topic('/x', INNER_T)
            writer.write('/x', b'\x00\x01\x00\x00' + bytes(12), 5)
            raise RuntimeError('boom')
    summary = bag_reader.bag_summary(tmp_path / 'bag')
    assert summary.complete and summary.counts == {'/x': 1}


def test_refusals(tmp_path, prefix):
    with BagWriter(tmp_path / 'bag', search_paths=[prefix]) as writer:
        writer.add_topic('/x', INNER_T)
        assert writer.add_topic('/x', INNER_T) == writer.add_topic('/x', 'demo_msgs/Inner')
        with pytest.raises(ValueError, match='already registered'):
            writer.add_topic('/x', SAMPLE_T)
        with pytest.raises(KeyError, match='/y'):
            writer.write('/y', b'', 0)
        with pytest.raises(ValueError, match='>= 0'):
            writer.write('/x', b'', -1)
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'bag')
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'bag' / 'bag_0.mcap')
    with pytest.raises(ValueError):
        BagWriter(tmp_path / 'other', compression='brotli')


def test_flush_by_time_and_size_keeps_the_file_readable(tmp_path, prefix):
    now = [0.0]
    payload = b'\x00\x01\x00\x00' + bytes(96)  # 100 bytes
    writer = BagWriter(tmp_path / 'bag', search_paths=[prefix], chunk_size=10_000,
                       flush_period_s=0.5, clock=lambda: now[0])
    writer.add_topic('/x', INNER_T)

    def durable():
        meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
        recovered = sum(1 for _ in bag_reader.read_messages(tmp_path / 'bag'))
        return meta['rosbag2_bagfile_information']['message_count'], recovered

    for i in range(3):
        writer.write('/x', payload, i)
    assert durable() == (0, 0)  # still in the open chunk
    now[0] = 0.6
    writer.write('/x', payload, 3)  # flush period passed: chunk of 4 closed and flushed
    assert durable() == (4, 4)
    writer.write('/x', payload, 4)
    now[0] = 1.2
    assert writer.maybe_flush() and durable() == (5, 5)
    assert not writer.maybe_flush()
    for i in range(200):  # 131 bytes per message -> a chunk every 77 messages
        writer.write('/x', payload, 5 + i)
    assert durable() == (5 + 154, 5 + 154)
    writer.close()
    summary = bag_reader.bag_summary(tmp_path / 'bag')
    assert summary.complete and summary.message_count == 205 and summary.chunk_count == 5


WRITER_SCRIPT = """
import sys, time
sys.path.insert(0, {sim!r})
from dualstage_bag.bag_writer import BagWriter
writer = BagWriter({out!r}, search_paths=[{prefix!r}], flush_period_s=3600.0,
                   chunk_size=1 << 30, fsync=False)
writer.add_topic('/x', 'demo_msgs/msg/Inner')
i = 0
while True:
    for half in range(2):
        for _ in range(25):
            writer.write('/x', b'\\x00\\x01\\x00\\x00' + i.to_bytes(4, 'little') + bytes(8),
                         i * 1000000)
            i += 1
        time.sleep(0.002)
    writer.flush()  # every chunk holds exactly 50 messages
    print(i, flush=True)
"""


@pytest.mark.process
def test_sigkilled_writer_leaves_a_readable_recording(tmp_path, prefix):
    from rosbags.highlevel import AnyReader

    out = tmp_path / 'killed'
    script = tmp_path / 'writer.py'
    script.write_text(WRITER_SCRIPT.format(sim=str(ROOT / 'dualstage_bag'), out=str(out),
                                           prefix=prefix))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        flushed = 0
        while flushed < 1000:
            line = proc.stdout.readline()
            assert line, 'writer died'
            flushed = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    mcap = out / 'killed_0.mcap'
    report = bag_reader.ReadReport()
    messages = list(bag_reader.read_messages(out, report=report))
    assert not report.complete and report.messages == len(messages)
    assert len(messages) >= flushed and len(messages) % 50 == 0
    assert [m.log_time_ns for m in messages] == [i * 1_000_000 for i in range(len(messages))]
    assert [int.from_bytes(m.data[4:8], 'little') for m in messages] == list(
        range(len(messages)))
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert flushed <= meta['message_count'] <= len(messages)
    summary = bag_reader.bag_summary(out)
    assert not summary.complete and summary.counts == {'/x': len(messages)}

    repaired = bag_reader.repair(out)
    assert repaired.messages == len(messages)
    assert (out / 'killed_0.mcap.truncated').is_file()
    assert bag_reader.bag_summary(mcap).complete
    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == len(messages)


def test_cores_import_without_rclpy():
    code = textwrap.dedent(f"""
        import sys
        sys.modules['rclpy'] = None  # any import of rclpy now fails
        sys.path.insert(0, {str(ROOT / 'dualstage_bag')!r})
        import dualstage_bag.bag_writer, dualstage_bag.bag_reader
        import dualstage_bag.msg_definitions, dualstage_bag.qos_profiles
        assert not [m for m, mod in sys.modules.items()
                    if mod is not None and m.startswith(('rclpy', 'rosidl', 'rosbag2'))]
    """)
    subprocess.run([sys.executable, '-c', code], check=True)


@pytest.mark.ros
def test_rclpy_serialized_project_messages_decode_everywhere(tmp_path):
    try:
        from dualstage_msgs.msg import CoarseReference, GovernorEvent
        from rclpy.serialization import deserialize_message, serialize_message
    except ImportError:
        pytest.skip('rclpy or the built dualstage_msgs not importable (source env.sh)')
    import array

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    ref = CoarseReference(step=7, horizon_n=3, status=CoarseReference.STATUS_SLOWED,
                          speed_scale=0.9, finished=False)
    ref.header.stamp.sec, ref.header.stamp.nanosec = 1, 25_000_000
    ref.ys_bar_x_m = array.array('d', [0.1, 0.2, 0.3])
    ref.ref_max_x_m = array.array('d', [1.0, 2.0, 3.0, 4.0])
    ref.terminal_x = [0.3, -0.01]
    event = GovernorEvent(step=7, kind=GovernorEvent.KIND_SLOWDOWN, target_index=-1,
                          speed_scale=0.9, cause='eq. 19 failed at k+N')
    with BagWriter(tmp_path / 'bag') as writer:  # definitions from AMENT_PREFIX_PATH
        writer.add_topic('/dualstage/coarse_ref', 'dualstage_msgs/msg/CoarseReference')
        writer.add_topic('/dualstage/events', 'dualstage_msgs/msg/GovernorEvent')
        writer.write('/dualstage/coarse_ref', serialize_message(ref), 1_025_000_000)
        writer.write('/dualstage/events', serialize_message(event), 1_025_000_000)
    raw = {m.topic: m.data for m in bag_reader.read_messages(tmp_path / 'bag')}
    assert deserialize_message(raw['/dualstage/coarse_ref'], CoarseReference) == ref
    assert deserialize_message(raw['/dualstage/events'], GovernorEvent) == event
    # the schema text agrees with rclpy's type support, field by field
    decoded = {d.topic: d.message for d in bag_reader.decode(tmp_path / 'bag')}
    got = decoded['/dualstage/coarse_ref']
    assert (got.step, got.horizon_n, got.status, got.speed_scale) == (7, 3, 1, 0.9)
    assert list(got.ys_bar_x_m) == [0.1, 0.2, 0.3]
    assert list(got.ref_max_x_m) == [1.0, 2.0, 3.0, 4.0]
    assert list(got.terminal_x) == [0.3, -0.01] and got.header.stamp.nanosec == 25_000_000
    assert decoded['/dualstage/events'].cause == 'eq. 19 failed at k+N'
    # rosbags is strict about trailing bytes; rclpy's serialize_message pads messages with
    # float64 sequences (16 zero bytes seen for CoarseReference; raw subscriptions deliver the
    # exact size), so it is checked on GovernorEvent only.
    with AnyReader([tmp_path / 'bag']) as reader:
        (connection,) = [c for c in reader.connections if c.topic == '/dualstage/events']
        ((_, _, data),) = list(reader.messages(connections=[connection]))
        assert reader.deserialize(data, connection.msgtype).target_index == -1
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as stream:
        channels = make_reader(stream).get_summary().channels.values()
        assert all(c.metadata['topic_type_hash'].startswith('RIHS01_') for c in channels)
