"""Tests of the offered_qos_profiles YAML (rosbag2 Jazzy's bag format 9; 8 still read)."""

import pytest
import yaml

from dualstage_bag.qos_profiles import (
    Durability, Duration, History, INFINITE, Liveliness, offered_qos_profiles_yaml,
    parse_offered_qos_profiles, policy_name, qos_yaml, QosProfile, Reliability)

# What `ros2 bag record` (Jazzy, Fast DDS) stores for a discovered publisher: the history is
# not discovered (UNKNOWN, depth 0), durations are RMW_DURATION_INFINITE. Bag format 9
# (rosbag2_storage qos.cpp: rmw_qos_*_policy_to_str, 'unknown' for UNKNOWN):
ROSBAG2_TEXT = (
    '- history: unknown\n'
    '  depth: 0\n'
    '  reliability: reliable\n'
    '  durability: volatile\n'
    '  deadline:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  lifespan:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  liveliness: automatic\n'
    '  liveliness_lease_duration:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  avoid_ros_namespace_conventions: false'
)
# The same profile in bag format 8 (Iron; integer rmw enums).
ROSBAG2_V8_TEXT = (
    '- history: 3\n'
    '  depth: 0\n'
    '  reliability: 1\n'
    '  durability: 2\n'
    '  deadline:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  lifespan:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  liveliness: 1\n'
    '  liveliness_lease_duration:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  avoid_ros_namespace_conventions: false'
)


def test_text_is_byte_identical_to_rosbag2():
    profile = QosProfile(history=History.UNKNOWN, depth=0)
    assert offered_qos_profiles_yaml([profile]) == ROSBAG2_TEXT
    assert offered_qos_profiles_yaml(profile) == ROSBAG2_TEXT
    assert offered_qos_profiles_yaml(profile, 8) == ROSBAG2_V8_TEXT
    assert parse_offered_qos_profiles(ROSBAG2_TEXT) == [profile]
    assert parse_offered_qos_profiles(ROSBAG2_V8_TEXT) == [profile]


@pytest.mark.parametrize('version', [8, 9])
def test_same_as_rosbags_writer(version):
    # rosbags (an independent implementation) dumps the same YAML for each version
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9

    infinite = QosTime(9223372036, 854775807)
    theirs = Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT,
                 QosDurability.TRANSIENT_LOCAL, infinite, QosTime(2, 500_000_000),
                 QosLiveliness.AUTOMATIC, infinite, False)
    ours = QosProfile(depth=7, reliability=Reliability.BEST_EFFORT,
                      durability=Durability.TRANSIENT_LOCAL,
                      lifespan=Duration.from_seconds(2.5))
    dump = dump_qos_v9 if version == 9 else dump_qos_v8
    expected = dump([theirs])
    expected = yaml.safe_load(expected) if isinstance(expected, str) else expected
    assert yaml.safe_load(offered_qos_profiles_yaml([ours], version)) == expected


def test_version_9_names_every_policy_as_rmw_does():
    assert [policy_name(h) for h in History] == [
        'system_default', 'keep_last', 'keep_all', 'unknown']
    assert [policy_name(r) for r in Reliability] == [
        'system_default', 'reliable', 'best_effort', 'unknown', 'best_available']
    assert [policy_name(d) for d in Durability] == [
        'system_default', 'transient_local', 'volatile', 'unknown', 'best_available']
    # MANUAL_BY_NODE is deprecated in rmw and has no name
    assert [policy_name(v) for v in Liveliness] == [
        'system_default', 'automatic', 'unknown', 'manual_by_topic', 'unknown',
        'best_available']
    for enum_cls in (History, Reliability, Durability):
        for value in enum_cls:
            profile = QosProfile(**{enum_cls.__name__.lower(): value})
            assert parse_offered_qos_profiles(offered_qos_profiles_yaml(profile)) == [profile]


def test_unsupported_version_and_unknown_names_are_refused():
    for version in (7, 10, True):
        with pytest.raises(ValueError, match='bag format version'):
            offered_qos_profiles_yaml(QosProfile(), version)
    with pytest.raises(ValueError, match="reliability policy 'sometimes'"):
        parse_offered_qos_profiles('- history: keep_last\n  reliability: sometimes\n')
    with pytest.raises(ValueError, match='not a mapping'):
        parse_offered_qos_profiles('- 3\n')
    with pytest.raises(ValueError, match='not valid YAML'):
        parse_offered_qos_profiles('- [\n')


def test_round_trip_and_integer_enums_in_version_8():
    profiles = [
        QosProfile(history=History.KEEP_LAST, depth=5, reliability=Reliability.BEST_EFFORT,
                   durability=Durability.TRANSIENT_LOCAL, deadline=Duration(0, 1_000_000),
                   lifespan=Duration.from_seconds(2.5), liveliness=Liveliness.MANUAL_BY_TOPIC,
                   avoid_ros_namespace_conventions=True),
        QosProfile(),
    ]
    text = offered_qos_profiles_yaml(profiles, 8)
    loaded = yaml.safe_load(text)
    assert isinstance(loaded, list) and len(loaded) == 2
    assert loaded[0] == {
        'history': 1, 'depth': 5, 'reliability': 2, 'durability': 1,
        'deadline': {'sec': 0, 'nsec': 1_000_000}, 'lifespan': {'sec': 2, 'nsec': 500_000_000},
        'liveliness': 3,
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': True}
    for item in loaded:
        for key in ('history', 'reliability', 'durability', 'liveliness'):
            assert type(item[key]) is int
    assert parse_offered_qos_profiles(text) == profiles
    assert parse_offered_qos_profiles(offered_qos_profiles_yaml(profiles)) == profiles


def test_plain_numbers_as_a_node_passes_them():
    profile = QosProfile(history=1, depth=1, reliability=1, durability=2)
    assert profile.reliability is Reliability.RELIABLE
    assert profile.to_dict()['depth'] == 1


@pytest.mark.parametrize('version', [8, 9])
def test_rosbags_reads_it(version):
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability
    from rosbags.rosbag2.metadata import parse_qos

    qos = parse_qos(offered_qos_profiles_yaml([QosProfile(depth=7)], version))
    assert qos[0].history == QosHistory.KEEP_LAST and qos[0].depth == 7
    assert qos[0].reliability == QosReliability.RELIABLE
    assert qos[0].durability == QosDurability.VOLATILE
    assert qos[0].deadline.sec == 9223372036


def test_parse_version_9_names_and_empty():
    text = ('- history: keep_last\n  depth: 3\n  reliability: best_effort\n'
            '  durability: volatile\n  liveliness: automatic\n')
    (profile,) = parse_offered_qos_profiles(text)
    assert profile.history is History.KEEP_LAST and profile.depth == 3
    assert profile.reliability is Reliability.BEST_EFFORT
    assert profile.deadline == INFINITE
    assert parse_offered_qos_profiles('') == [] and parse_offered_qos_profiles('[]') == []
    assert offered_qos_profiles_yaml([]) == '[]'


def test_infinite_durations():
    assert INFINITE.is_infinite
    assert Duration(2147483647, 4294967295).is_infinite  # Foxy-era values rosbag2 still reads
    assert Duration(2147483647, 2147483647).is_infinite
    assert Duration.from_seconds(float('inf')) == INFINITE
    assert not Duration(0, 0).is_infinite


@pytest.mark.parametrize('kwargs', [
    {'reliability': 9}, {'history': -1}, {'durability': 7}, {'liveliness': 6}, {'depth': -1}])
def test_invalid_values_are_refused(kwargs):
    with pytest.raises(ValueError):
        QosProfile(**kwargs)


def test_qos_yaml_accepts_profile_list_text_or_none():
    assert qos_yaml(None) == offered_qos_profiles_yaml([QosProfile()])
    assert qos_yaml(ROSBAG2_TEXT) == ROSBAG2_TEXT
    assert qos_yaml(ROSBAG2_V8_TEXT) == ROSBAG2_TEXT  # rewritten in the bag's version
    assert qos_yaml(ROSBAG2_TEXT, 8) == ROSBAG2_V8_TEXT
    with pytest.raises(ValueError):
        qos_yaml('history: 1')  # not a list


def test_an_alias_bomb_in_a_bag_is_refused_before_expanding():
    # offered_qos_profiles comes from a bag file, which may come from anywhere
    bomb = '- &a [x, x, x, x, x, x, x, x, x]\n' + ''.join(
        f'- &{c} [{", ".join(["*" + p] * 9)}]\n' for p, c in zip('abcdefgh', 'bcdefghi'))
    with pytest.raises(ValueError, match=r'alias \*a refused'):
        parse_offered_qos_profiles(bomb)
