"""The run id (dualstage_common.run_scope): ids, the filter, the run id read from raw CDR."""

import pytest

from dualstage_common.run_scope import cdr_run_id, default_run_id, new_run_id, RUN_ID_ENV
from dualstage_common.run_scope import RunScope, validate_run_id


class Msg:
    """A stand-in message: any object with a run_id attribute."""

    def __init__(self, run_id=''):
        self.run_id = run_id


class Pub:
    """A stand-in publisher that keeps what it published."""

    def __init__(self):
        self.sent = []
        self.topic_name = '/dualstage/state'

    def publish(self, msg):
        self.sent.append(msg.run_id)

    def get_subscription_count(self):
        return 3


def test_foreign_messages_are_counted_reported_once_and_never_passed_on():
    reports, passed = [], []
    scope = RunScope('run_a-1', lambda topic, theirs: reports.append((topic, theirs)))
    handler = scope.accept('/dualstage/state', passed.append)
    mine, theirs = Msg('run_a-1'), Msg('run_b-2')
    for msg in (mine, theirs, theirs, mine, Msg('')):
        handler(msg)
    assert passed == [mine, mine]
    assert scope.foreign == {'/dualstage/state': 3} and scope.foreign_total == 3
    assert reports == [('/dualstage/state', 'run_b-2')]   # once per topic


def test_publisher_stamps_every_message_and_passes_the_rest_through():
    scope = RunScope('run_a-1')
    pub = Pub()
    wrapped = scope.publisher(pub)
    msg = Msg('run_other')
    wrapped.publish(msg)
    assert pub.sent == ['run_a-1'] and msg.run_id == 'run_a-1'
    assert wrapped.get_subscription_count() == 3 and wrapped.topic_name == '/dualstage/state'


@pytest.mark.parametrize('bad', ['a b', 'x' * 65, 'a:1', 'ä', 'a/b', 5])
def test_bad_run_ids_are_refused(bad):
    with pytest.raises(ValueError, match='run_id'):
        validate_run_id(bad)
    with pytest.raises(ValueError):
        RunScope(bad)


def test_new_run_ids_differ_start_with_a_letter_and_are_valid():
    ids = {new_run_id('run_20261217-110000') for _ in range(50)}
    assert len(ids) == 50
    assert all(i.startswith('run_20261217-110000-') for i in ids)
    odd = new_run_id('12:30 my run/x')
    assert validate_run_id(odd) == odd and odd[0].isalpha()
    assert len(new_run_id('y' * 200)) <= 64


def test_default_run_id_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(RUN_ID_ENV, raising=False)
    assert default_run_id() == ''
    monkeypatch.setenv(RUN_ID_ENV, 'bench-7')
    assert default_run_id() == 'bench-7'
    monkeypatch.setenv(RUN_ID_ENV, 'bad id')
    with pytest.raises(ValueError):
        default_run_id()


@pytest.mark.parametrize('data', [b'', b'\x00\x01\x00\x00' + b'\x00' * 8,
                                  b'\x00\x01\x00\x00' + b'\x00' * 8 + b'\xff\xff\xff\x7f',
                                  b'\x01\x01' + b'\x00' * 30])
def test_cdr_run_id_of_garbage_is_none(data):
    assert cdr_run_id(data) is None


@pytest.mark.ros
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'table', 'x' * 17])
@pytest.mark.parametrize('run_id', ['', 'r', 'run_20261217-110000-1a2b3c4d'])
def test_cdr_run_id_reads_every_message_type_as_rclpy_serializes_it(frame_id, run_id):
    """The recorder's raw read agrees with rclpy for every type and alignment of frame_id."""
    from rclpy.serialization import serialize_message

    from dualstage_common import topics
    from dualstage_bag.recorder_node import message_class
    for type_name in topics.TOPIC_TYPES.values():
        msg = message_class(type_name)()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec = 12
        msg.run_id = run_id
        assert cdr_run_id(serialize_message(msg)) == run_id, type_name
