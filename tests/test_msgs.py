"""Every dualstage_msgs message round-trips through rclpy.serialization and over DDS."""

import array
import importlib
import itertools
import math
from pathlib import Path
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

EXPECTED = {'FineReference', 'CoarseReference', 'CoarseCommand', 'FineCommand', 'StageState',
            'GovernorEvent', 'TargetArrival'}
ROOT = Path(__file__).resolve().parent.parent
MSG_NAMES = sorted(p.stem for p in (ROOT / 'dualstage_msgs' / 'msg').glob('*.msg'))

INT_RANGES = {  # type -> a non-default value near the top of its range
    'uint8': 250, 'int8': -100, 'uint16': 65000, 'int16': -32000,
    'uint32': 2**32 - 3, 'int32': -(2**31) + 3, 'uint64': 2**64 - 5, 'int64': -(2**63) + 5,
    'octet': 7, 'char': 65,
}


def message_class(name):
    """Return dualstage_msgs.msg.<name>."""
    return getattr(importlib.import_module('dualstage_msgs.msg'), name)


def fill(msg, counter):
    """Set every field of msg to a distinct non-default value; return msg."""
    for field, kind in msg.get_fields_and_field_types().items():
        setattr(msg, field, value_for(kind, getattr(msg, field), counter))
    return msg


def value_for(kind, current, counter):
    """Return a non-default value of ROS IDL type `kind` (scalars, arrays, sequences, nested)."""
    if kind.startswith('sequence<') or kind.endswith(']'):
        if kind.startswith('sequence<'):
            base = kind[len('sequence<'):-1]
        else:
            base = kind[:kind.index('[')]
        if kind.endswith(']'):
            size = int(kind[kind.index('[') + 1:-1].lstrip('<='))
        else:
            size = 5
        if base in ('double', 'float'):
            values = [next(counter) * 0.125 + 0.001 for _ in range(size)]
            return np.array(values) if kind.endswith(']') and '<=' not in kind else \
                array.array('d' if base == 'double' else 'f', values)
        raise AssertionError(f'test does not know how to fill {kind}')
    if kind in ('double', 'float'):
        return -(next(counter) + 0.5) * math.pi
    if kind in INT_RANGES:
        return INT_RANGES[kind] - next(counter) % 2
    if kind == 'boolean':
        return not current
    if kind in ('string', 'wstring'):
        return f'cause #{next(counter)}: stroke ±3 mm'
    if '/' in kind:
        nested = current
        if kind == 'builtin_interfaces/Time':
            nested.sec, nested.nanosec = 1234 + next(counter), 567_890_123
            return nested
        return fill(nested, counter)
    raise AssertionError(f'test does not know how to fill {kind}')


def assert_same(a, b):
    """Compare two messages field by field (arrays exactly)."""
    assert type(a) is type(b)
    for field, kind in a.get_fields_and_field_types().items():
        x, y = getattr(a, field), getattr(b, field)
        if hasattr(x, 'get_fields_and_field_types'):
            assert_same(x, y)
        elif kind.startswith('sequence<') or kind.endswith(']'):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)
        else:
            assert x == y, field
    assert a == b


def sample(name):
    """Return a filled instance of message `name`."""
    return fill(message_class(name)(), itertools.count(1))


def test_expected_messages_exist():
    """The interface package defines the messages of the README topic table."""
    assert set(MSG_NAMES) == EXPECTED


@pytest.mark.parametrize('name', MSG_NAMES)
def test_message_fields_are_not_default(name):
    """The filled sample differs from the default message in every field."""
    default, msg = message_class(name)(), sample(name)
    for field in msg.get_fields_and_field_types():
        assert np.any(np.asarray(getattr(default, field) != getattr(msg, field))) or \
            getattr(default, field) != getattr(msg, field), field


@pytest.mark.parametrize('name', MSG_NAMES)
def test_serialization_round_trip(name):
    """serialize_message -> deserialize_message gives back every field."""
    from rclpy.serialization import deserialize_message, serialize_message
    msg = sample(name)
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 8
    back = deserialize_message(data, type(msg))
    assert_same(msg, back)


def test_publish_subscribe_in_one_executor(ros_test_environment):
    """Each message goes from a publisher node to a subscriber node in one executor."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    context = Context()
    rclpy.init(context=context)
    try:
        talker = rclpy.create_node('msgs_talker', context=context)
        listener = rclpy.create_node('msgs_listener', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(talker)
        executor.add_node(listener)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        sent = {name: sample(name) for name in MSG_NAMES}
        received = {}
        publishers = {}
        for name in MSG_NAMES:
            topic = f'/dualstage_test/{name}'
            publishers[name] = talker.create_publisher(message_class(name), topic, qos)
            listener.create_subscription(
                message_class(name), topic,
                lambda msg, name=name: received.setdefault(name, msg), qos)
        deadline = time.monotonic() + 120.0
        while len(received) < len(sent) and time.monotonic() < deadline:
            for name, pub in publishers.items():
                if name not in received and pub.get_subscription_count() > 0:
                    pub.publish(sent[name])
            executor.spin_once(timeout_sec=0.05)
        assert set(received) == set(sent), f'missing: {sorted(set(sent) - set(received))}'
        for name in MSG_NAMES:
            assert_same(sent[name], received[name])
        assert ros_test_environment == str(context.get_domain_id())
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_coarse_reference_carries_the_chord_form_both_ways():
    # issue 13.1: ref(k+1..k+N) and w(k+1..k+N+1) travel with the horizon; an empty field (a
    # recording made before) gives a horizon without them (the MPC's per-period rows)
    from builtin_interfaces.msg import Time
    from dualstage_common.pattern import Pattern
    from dualstage_common.plant_config import PlantConfig
    from dualstage_common.ros_convert import coarse_horizon_of, coarse_reference_msg
    from dualstage_governor.config import GovernorConfig
    from dualstage_governor.governor import Governor
    gov = Governor(PlantConfig.from_params({}), GovernorConfig(),
                   Pattern.from_points([(0.0, 0.0), (0.03, 0.01), (0.06, 0.0)]))
    for _ in range(12):
        step = gov.step()
    msg = coarse_reference_msg(step, Time())
    back = coarse_horizon_of(msg)
    for ax in range(2):
        h, b = step.horizon[ax], back[ax]
        assert h.chord_form and b.chord_form
        np.testing.assert_array_equal(b.ref_pos_m, h.ref_pos_m)
        np.testing.assert_array_equal(b.chord_dev_m, h.chord_dev_m)
        assert b.delta_vel_mps == h.delta_vel_mps
    assert np.any(step.horizon.x.chord_dev_m > 0.0)        # the reference curves somewhere
    for name in ('ref_x_m', 'ref_y_m', 'chord_dev_x_m', 'chord_dev_y_m'):
        setattr(msg, name, [])
    assert not any(h.chord_form for h in coarse_horizon_of(msg))


def test_target_arrival_round_trips_through_its_message():
    # dualstage_sim.ros_convert.target_arrival_msg, serialized as the sim publishes it, read
    # back by the report's arrivals_from_messages: the same arrival, stamped with its tick
    from rclpy.serialization import deserialize_message, serialize_message

    from dualstage_common import topics
    from dualstage_common.ros_convert import stamp_ns, stamp_of
    from dualstage_msgs.msg import TargetArrival as TargetArrivalMsg
    from dualstage_sim.arrivals import TargetArrival
    from dualstage_sim.recording import arrivals_from_messages
    from dualstage_sim.ros_convert import target_arrival_msg
    arrivals = [TargetArrival(7, 0, 0, (0.0, 0.0), True),
                TargetArrival(3, 1, 2**31 - 1, (1.2345678901234e-6, -3.5e-7), True),
                TargetArrival(12, 2, 40_001, (-2e-5, 1e-3), False)]
    tf_ns = 1_000_000
    msgs = [deserialize_message(serialize_message(
        target_arrival_msg(a, stamp_of(a.tick * tf_ns))), TargetArrivalMsg) for a in arrivals]
    assert [stamp_ns(m.header.stamp) for m in msgs] == [a.tick * tf_ns for a in arrivals]
    assert arrivals_from_messages([(topics.ARRIVALS, m) for m in msgs]) == arrivals
