"""
Recordings open in Foxglove and rosbags: every message decodes with their published libraries.

Foxglove's own parsing stack (@mcap/core, @foxglove/rosmsg, @foxglove/rosmsg2-serialization,
pinned in tools/foxglove_check/package-lock.json, installed by `make bootstrap` with npm ci)
runs in node on a recording of every dualstage message type; rosbags (an independent Python
implementation) decodes the same bag. Both must give back the values that were written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import shutil
import subprocess

import pytest

from dualstage_bag import bag_reader
from dualstage_bag.bag_writer import BagWriter
from dualstage_bag.msg_definitions import full_definition
from dualstage_common import topics

ROOT = Path(__file__).resolve().parent.parent
CHECK_DIR = ROOT / 'tools' / 'foxglove_check'
SCRIPT = CHECK_DIR / 'decode.mjs'
MSG_PATHS = [str(ROOT)]  # dualstage_msgs/msg/*.msg from the source tree; std types embedded
N_PER_TOPIC = 25


@pytest.fixture(scope='module')
def foxglove():
    """Return a function running decode.mjs on a file: (returncode, stdout, stderr)."""
    node = shutil.which('node')
    installed = (CHECK_DIR / 'node_modules' / '@foxglove' / 'rosmsg').is_dir()
    if node is None or not installed:
        why = ('node is not installed' if node is None else
               'tools/foxglove_check/node_modules missing: run `make bootstrap`')
        if os.environ.get('DUALSTAGE_REQUIRE_ROS') == '1':
            pytest.fail(why)
        pytest.skip(why)

    def run(path: Path, *extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([node, str(SCRIPT), str(path), *extra], capture_output=True,
                              text=True, timeout=300, check=False)
    return run


_FIELD = re.compile(r'^\s*([A-Za-z0-9_/]+)(\[(\d*)\])?\s+([a-z][a-z0-9_]*)\s*(#.*)?$')


def _fields(type_name: str) -> list[tuple[str, str, int | None, bool]]:
    """Return (type, name, fixed length or None, is_array) of each field of a project msg."""
    package, name = type_name.split('/')[0], type_name.split('/')[-1]
    text = (ROOT / package / 'msg' / f'{name}.msg').read_text()
    out = []
    for line in text.splitlines():
        match = _FIELD.match(line)
        if match is None or '=' in line.split('#')[0]:
            continue  # comments, blank lines, constants
        kind, array, length, field = match.group(1), match.group(2), match.group(3), \
            match.group(4)
        out.append((kind, field, int(length) if length else None, array is not None))
    return out


def _scalar(kind: str, k: int, j: int):
    if kind.startswith('float'):
        return (k + 1) * 0.125 - j * 1e-3 - 0.37
    if kind == 'bool':
        return (k + j) % 2 == 1
    if kind == 'string':
        return f'run {k}: field {j}'
    if kind.startswith('int'):
        return (k * 7 + j) % 100 - 50
    return (k * 7 + j) % 200  # unsigned


def sample(type_name: str, k: int) -> dict:
    """Return message k of a project type as a dict, every field set to a distinct value."""
    out: dict = {}
    for j, (kind, field, length, is_array) in enumerate(_fields(type_name)):
        if kind in ('std_msgs/Header', 'Header'):
            out[field] = {'stamp': {'sec': 1 + k // 1000, 'nanosec': (k % 1000) * 1_000_000},
                          'frame_id': 'table'}
        elif is_array:
            n = length if length is not None else k % 4
            out[field] = [_scalar(kind, k + i, j) for i in range(n)]
        else:
            out[field] = _scalar(kind, k, j)
    return out


def stamp_ns(message: dict) -> int:
    """Return the header stamp of a sample [ns]."""
    stamp = message['header']['stamp']
    return stamp['sec'] * 1_000_000_000 + stamp['nanosec']


def write_every_type(path: Path, **writer_kwargs) -> dict[str, list[dict]]:
    """Record N_PER_TOPIC messages on every /dualstage topic; return what was written."""
    from mcap_ros2._dynamic import serialize_dynamic

    written: dict[str, list[dict]] = {}
    with BagWriter(path, search_paths=MSG_PATHS, **writer_kwargs) as writer:
        encoders = {}
        for topic, type_name in topics.TOPIC_TYPES.items():
            writer.add_topic(topic, type_name)
            encoders[topic] = serialize_dynamic(
                type_name, full_definition(type_name, MSG_PATHS))[type_name]
            written[topic] = []
        for k in range(N_PER_TOPIC):
            for topic, type_name in topics.TOPIC_TYPES.items():
                message = sample(type_name, k)
                writer.write(topic, encoders[topic](message), stamp_ns(message))
                written[topic].append(message)
    return written


def same(ours, theirs, where: str = '') -> None:
    """Assert a written value equals a decoded one (int64 may come back as a string)."""
    if isinstance(ours, dict):
        assert isinstance(theirs, dict), where
        for key, value in ours.items():
            assert key in theirs, f'{where}.{key} missing'
            same(value, theirs[key], f'{where}.{key}')
    elif isinstance(ours, list):
        theirs = list(theirs)
        assert len(ours) == len(theirs), where
        for i, (a, b) in enumerate(zip(ours, theirs)):
            same(a, b, f'{where}[{i}]')
    elif isinstance(ours, bool):
        assert theirs is ours or theirs == ours, where
    elif isinstance(ours, int) and isinstance(theirs, str):
        assert int(theirs) == ours, where
    else:
        assert theirs == ours, f'{where}: {theirs!r} != {ours!r}'


def foxglove_messages(result: subprocess.CompletedProcess) -> dict[str, list[dict]]:
    """Return the decoded messages per topic from decode.mjs output."""
    assert result.returncode == 0, result.stderr
    out: dict[str, list[dict]] = {}
    for line in result.stdout.splitlines():
        item = json.loads(line)
        out.setdefault(item['topic'], []).append(item)
    return out


def rosbags_plain(value):
    """Return a rosbags message as plain dicts and lists."""
    import dataclasses

    import numpy as np
    if dataclasses.is_dataclass(value):
        return {f.name: rosbags_plain(getattr(value, f.name))
                for f in dataclasses.fields(value)
                if not f.name.startswith('__') and not f.name.isupper()}  # no constants
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [rosbags_plain(v) for v in value]
    return value


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_foxglove_decodes_every_message_type(tmp_path, foxglove, compression):
    path = tmp_path / 'every_type.mcap'
    written = write_every_type(path, compression=compression, chunk_size=2048)
    decoded = foxglove_messages(foxglove(path))
    assert set(decoded) == set(topics.TOPIC_TYPES)
    for topic, messages in written.items():
        got = decoded[topic]
        assert [g['schema'] for g in got] == [topics.TOPIC_TYPES[topic]] * len(messages)
        assert [int(g['log_time_ns']) for g in got] == [stamp_ns(m) for m in messages]
        for k, (ours, theirs) in enumerate(zip(messages, got)):
            same(ours, theirs['message'], f'{topic}#{k}')


def test_rosbags_decodes_every_message_type(tmp_path):
    from rosbags.highlevel import AnyReader

    written = write_every_type(tmp_path / 'every_type')  # a bag directory (metadata.yaml)
    seen: dict[str, list] = {topic: [] for topic in written}
    with AnyReader([tmp_path / 'every_type']) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == topics.TOPIC_TYPES
        for connection, timestamp, raw in reader.messages():
            message = rosbags_plain(reader.deserialize(raw, connection.msgtype))
            assert timestamp == stamp_ns(message)
            seen[connection.topic].append(message)
    for topic, messages in written.items():
        assert len(seen[topic]) == len(messages)
        for k, (ours, theirs) in enumerate(zip(messages, seen[topic])):
            same(ours, theirs, f'{topic}#{k}')


def test_foxglove_rejects_the_old_dependency_spelling(tmp_path, foxglove):
    # the check can fail: the schema text this project wrote before issue 15
    # ('MSG: std_msgs/msg/Header' for a field spelled 'std_msgs/Header') is refused
    from mcap_ros2._dynamic import serialize_dynamic

    type_name = topics.TOPIC_TYPES[topics.STATE]
    good = full_definition(type_name, MSG_PATHS)
    assert 'MSG: std_msgs/Header\n' in good
    old = good.replace('MSG: std_msgs/Header', 'MSG: std_msgs/msg/Header')
    path = tmp_path / 'old.mcap'
    with BagWriter(path, search_paths=MSG_PATHS) as writer:
        writer.add_topic(topics.STATE, type_name, definition=old)
        message = sample(type_name, 0)
        writer.write(topics.STATE, serialize_dynamic(type_name, good)[type_name](message),
                     stamp_ns(message))
    result = foxglove(path)
    assert result.returncode == 1
    assert 'std_msgs/Header' in result.stderr and 'rejected' in result.stderr


def test_foxglove_check_is_pinned():
    lock = json.loads((CHECK_DIR / 'package-lock.json').read_text())
    wanted = json.loads((CHECK_DIR / 'package.json').read_text())['dependencies']
    for name in ('@mcap/core', '@foxglove/rosmsg', '@foxglove/rosmsg2-serialization'):
        assert re.fullmatch(r'\d+\.\d+\.\d+', wanted[name]), f'{name} is not pinned exactly'
        assert lock['packages'][f'node_modules/{name}']['version'] == wanted[name]
        assert lock['packages'][f'node_modules/{name}']['integrity'].startswith('sha512-')


@pytest.fixture(scope='module')
def graph_recording(tmp_path_factory):
    """Return (bag directory, params, pattern) of a lockstep graph run with the recorder."""
    import rclpy

    from graph_harness import DEFAULT_PARAMS, run_graph_in_process
    base = tmp_path_factory.mktemp('graph')
    pattern = base / 'two.csv'
    pattern.write_text('x,y\n0,0\n0.004,-0.003\n')
    out = base / 'run'
    rclpy.init()
    try:
        sim, _, _ = run_graph_in_process(DEFAULT_PARAMS, pattern, recorder_out=out,
                                         timeout_s=240.0)
    finally:
        rclpy.try_shutdown()
    assert sim.status == 'finished'
    return out, DEFAULT_PARAMS, pattern


@pytest.mark.ros
@pytest.mark.slow
def test_foxglove_and_rosbags_decode_a_lockstep_graph_recording(graph_recording, foxglove):
    from rosbags.highlevel import AnyReader

    out = graph_recording[0]
    summary = bag_reader.bag_summary(out)
    assert summary.complete and summary.counts[topics.STATE] > 100
    decoded = foxglove_messages(foxglove(bag_reader.resolve_mcap(out)))
    assert {t: len(m) for t, m in decoded.items()} == {
        t: n for t, n in summary.counts.items() if n}
    with AnyReader([out]) as reader:
        by_topic: dict[str, list] = {}
        for connection, timestamp, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(
                (timestamp, rosbags_plain(reader.deserialize(raw, connection.msgtype))))
    for topic, theirs in decoded.items():
        ours = by_topic[topic]
        assert len(ours) == len(theirs)
        for k, ((timestamp, message), fox) in enumerate(zip(ours, theirs)):
            assert int(fox['log_time_ns']) == timestamp == stamp_ns(message)
            same(message, fox['message'], f'{topic}#{k}')


def rewrite_as_version_8(source: Path, target: Path) -> None:
    """Copy a recording message by message into a bag of format version 8 (an old bag)."""
    from mcap.reader import make_reader

    with open(bag_reader.resolve_mcap(source), 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        with BagWriter(target, bag_format_version=8) as writer:
            for channel in summary.channels.values():
                schema = summary.schemas[channel.schema_id]
                writer.add_topic(channel.topic, schema.name,
                                 qos=channel.metadata['offered_qos_profiles'],
                                 definition=schema.data.decode())
            for _, channel, message in reader.iter_messages(log_time_order=True):
                writer.write(channel.topic, message.data, message.log_time)


@pytest.mark.ros
@pytest.mark.slow
def test_report_and_replay_read_a_version_8_bag(graph_recording, tmp_path, capsys):
    from dualstage_bag.qos_profiles import parse_offered_qos_profiles
    from dualstage_sim.report_cli import report_main

    out, params, pattern = graph_recording
    old = tmp_path / 'old'
    rewrite_as_version_8(out, old)
    meta = (old / 'metadata.yaml').read_text()
    assert 'version: 8\n' in meta and 'history: 1' in meta
    new_summary, old_summary = bag_reader.bag_summary(out), bag_reader.bag_summary(old)
    assert old_summary.counts == new_summary.counts
    for topic, info in old_summary.topics.items():
        assert info.offered_qos_profiles.startswith('- history: 1\n')
        assert parse_offered_qos_profiles(info.offered_qos_profiles) == \
            parse_offered_qos_profiles(new_summary.topics[topic].offered_qos_profiles)
    schedules = [list(bag_reader.replay_schedule(bag_reader.read_messages(p), rate=2.0))
                 for p in (out, old)]
    assert schedules[0] == schedules[1]
    reports = []
    for path in (out, old):
        assert report_main([str(path), '--params', str(params), '--pattern', str(pattern),
                            '--out', str(tmp_path / f'report_{path.name}'),
                            '--no-plots']) == 0   # the metrics are compared
        reports.append(json.loads(capsys.readouterr().out))
    assert reports[0] == reports[1] and reports[0]['points_reached'] == 2
