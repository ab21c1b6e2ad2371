"""
rosbag2's `offered_qos_profiles` (bag format version 9, as Jazzy writes it) without rclpy.

Version 9 (Jazzy) names the policies ('keep_last', 'reliable', 'volatile', 'automatic'; the
names of rmw's qos_string_conversions) and stores the profiles in metadata.yaml as a YAML list;
version 8 (Iron, and Jazzy bags written by this project before issue 15) used the rmw enum
integers and a YAML text. Both are read.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
from typing import Any, Dict, List, Sequence, Union

import yaml

from dualstage_common.input_files import safe_load_no_aliases

# rmw_time_t that rmw implementations report (and rosbag2 Jazzy records) for "infinite":
# RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}. rosbag2 also reads the Foxy-era
# Fast DDS value {2147483647 s, 4294967295 ns} as infinite, but no longer writes it.
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807
FOXY_FASTRTPS_INFINITE = (2147483647, 4294967295)
FOXY_CONNEXT_INFINITE = (2147483647, 2147483647)
FOXY_CYCLONEDDS_INFINITE = (9223372036, 854775807)  # 0x7FFF_FFFF_FFFF_FFFF ns, = INFINITE
LATEST_VERSION = 9  # bag format version rosbag2 Jazzy writes
SUPPORTED_VERSIONS = (8, 9)


class History(enum.IntEnum):
    """rmw_qos_history_policy_e."""

    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2
    UNKNOWN = 3


class Reliability(enum.IntEnum):
    """rmw_qos_reliability_policy_e."""

    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class Durability(enum.IntEnum):
    """rmw_qos_durability_policy_e."""

    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class Liveliness(enum.IntEnum):
    """rmw_qos_liveliness_policy_e."""

    SYSTEM_DEFAULT = 0
    AUTOMATIC = 1
    MANUAL_BY_NODE = 2
    MANUAL_BY_TOPIC = 3
    UNKNOWN = 4
    BEST_AVAILABLE = 5


# Policy names of bag format 9 (rmw's *_policy_to_str); a value without a name (UNKNOWN, and
# the deprecated MANUAL_BY_NODE) is written 'unknown', as rosbag2 does for UNKNOWN.
_POLICY_NAMES: Dict[type, Dict[int, str]] = {
    History: {0: 'system_default', 1: 'keep_last', 2: 'keep_all'},
    Reliability: {0: 'system_default', 1: 'reliable', 2: 'best_effort', 4: 'best_available'},
    Durability: {0: 'system_default', 1: 'transient_local', 2: 'volatile',
                 4: 'best_available'},
    Liveliness: {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic',
                 5: 'best_available'},
}
UNKNOWN_NAME = 'unknown'


def policy_name(value: enum.IntEnum) -> str:
    """Return the bag format 9 name of a policy value ('keep_last', ...; else 'unknown')."""
    return _POLICY_NAMES[type(value)].get(int(value), UNKNOWN_NAME)


def check_version(version: int) -> int:
    """Return `version` if this module writes it (8 or 9), else raise ValueError."""
    if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
        raise ValueError(f'bag format version must be one of {list(SUPPORTED_VERSIONS)}, '
                         f'got {version!r}')
    return int(version)


@dataclass(frozen=True)
class Duration:
    """An rmw_time_t: seconds and nanoseconds."""

    sec: int = INFINITE_SEC
    nsec: int = INFINITE_NSEC

    @classmethod
    def from_seconds(cls, seconds: float) -> 'Duration':
        """Return the duration of `seconds` (>= 0), or infinite for math.inf."""
        if seconds != seconds or seconds < 0:
            raise ValueError(f'duration must be >= 0 s, got {seconds}')
        if seconds == float('inf'):
            return cls()
        total_ns = int(round(seconds * 1e9))
        return cls(total_ns // 1_000_000_000, total_ns % 1_000_000_000)

    @property
    def is_infinite(self) -> bool:
        """Return True for RMW_DURATION_INFINITE or the Foxy-era Fast DDS value."""
        return (self.sec, self.nsec) in ((INFINITE_SEC, INFINITE_NSEC), FOXY_FASTRTPS_INFINITE,
                                         FOXY_CONNEXT_INFINITE)


INFINITE = Duration()


@dataclass(frozen=True)
class QosProfile:
    """
    One offered QoS profile as rosbag2 records it (plain numbers, no rclpy).

    A node fills it from its publisher's rclpy QoSProfile, e.g.
    `QosProfile(history=int(q.history), depth=q.depth, reliability=int(q.reliability),
    durability=int(q.durability))`; rclpy's policy enums have the rmw integer values.
    """

    history: int = History.KEEP_LAST
    depth: int = 10
    reliability: int = Reliability.RELIABLE
    durability: int = Durability.VOLATILE
    deadline: Duration = INFINITE
    lifespan: Duration = INFINITE
    liveliness: int = Liveliness.AUTOMATIC
    liveliness_lease_duration: Duration = INFINITE
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        """Check each policy against its rmw enum and the depth range."""
        for name, enum_cls in (('history', History), ('reliability', Reliability),
                               ('durability', Durability), ('liveliness', Liveliness)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_cls(int(value)))
            except ValueError:
                raise ValueError(f'{name} {value!r} is not one of '
                                 f'{[int(m) for m in enum_cls]}') from None
        if not 0 <= int(self.depth) < 2 ** 32:
            raise ValueError(f'depth must be in [0, 2^32), got {self.depth}')
        for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            value = getattr(self, name)
            if isinstance(value, (tuple, list)):
                object.__setattr__(self, name, Duration(int(value[0]), int(value[1])))
            elif isinstance(value, dict):
                object.__setattr__(self, name, Duration(int(value['sec']), int(value['nsec'])))

    def to_dict(self, version: int = LATEST_VERSION) -> Dict[str, Any]:
        """
        Return rosbag2's mapping of the profile, keys in its order, {sec, nsec} durations.

        version 9: policies by name ('keep_last', ...); version 8: rmw enum integers.
        """
        check_version(version)

        def duration(d: Duration) -> Dict[str, int]:
            return {'sec': int(d.sec), 'nsec': int(d.nsec)}

        def policy(value: enum.IntEnum) -> Any:
            return int(value) if version < 9 else policy_name(value)

        return {
            'history': policy(self.history),
            'depth': int(self.depth),
            'reliability': policy(self.reliability),
            'durability': policy(self.durability),
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': policy(self.liveliness),
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }


QosLike = Union[QosProfile, Sequence[QosProfile], str, None]


def offered_qos_profiles_list(profiles: Union[QosProfile, Sequence[QosProfile]],
                              version: int = LATEST_VERSION) -> List[Dict[str, Any]]:
    """Return the profiles as rosbag2 puts them in metadata.yaml from version 9: a list."""
    if isinstance(profiles, QosProfile):
        profiles = [profiles]
    return [profile.to_dict(version) for profile in profiles]


def offered_qos_profiles_yaml(profiles: Union[QosProfile, Sequence[QosProfile]],
                              version: int = LATEST_VERSION) -> str:
    """
    Return the YAML text rosbag2 stores for a topic's offered QoS profiles.

    This is the MCAP channel's 'offered_qos_profiles' metadata (and, up to version 8, the
    string in metadata.yaml): the same block-style sequence yaml-cpp's YAML::Dump emits (keys
    in rosbag2's order, no trailing newline); an empty list is '[]'.
    """
    check_version(version)
    if isinstance(profiles, QosProfile):
        profiles = [profiles]
    if not profiles:
        return '[]'
    lines: List[str] = []
    for profile in profiles:
        entries = list(profile.to_dict(version).items())
        for index, (key, value) in enumerate(entries):
            prefix = '- ' if index == 0 else '  '
            if isinstance(value, dict):
                lines.append(f'{prefix}{key}:')
                lines.extend(f'    {k}: {v}' for k, v in value.items())
            elif isinstance(value, bool):
                lines.append(f'{prefix}{key}: {"true" if value else "false"}')
            else:
                lines.append(f'{prefix}{key}: {value}')
    return '\n'.join(lines)


def _enum_value(enum_cls: type, value: Any) -> int:
    if isinstance(value, str) and not value.lstrip('-').isdigit():
        # bag format 9 writes lower-case names
        try:
            return int(enum_cls[value.upper()])
        except KeyError:
            raise ValueError(f'{enum_cls.__name__.lower()} policy {value!r} is not one of '
                             f'{sorted(n.lower() for n in enum_cls.__members__)}') from None
    return int(enum_cls(int(value)))


def parse_offered_qos_profiles(text: Union[str, List[Dict[str, Any]], None]) -> List[QosProfile]:
    """Parse offered_qos_profiles (v8 integer enums or v9 names; YAML text or list)."""
    if text is None or text == '':
        return []
    try:
        # a bag may come from anywhere: no alias (a few bytes that expand to gigabytes)
        items = safe_load_no_aliases(text) if isinstance(text, str) else text
    except yaml.YAMLError as exc:
        raise ValueError(f'offered_qos_profiles is not valid YAML ({exc})') from None
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f'offered_qos_profiles is not a YAML list: {text!r:.200}')
    out = []
    for item in items:
        if not isinstance(item, dict):
            raise ValueError(f'offered_qos_profiles entry is not a mapping: {item!r:.200}')
        def duration(key: str) -> Duration:
            value = item.get(key) or {}
            return Duration(int(value.get('sec', INFINITE_SEC)),
                            int(value.get('nsec', INFINITE_NSEC)))

        out.append(QosProfile(
            history=_enum_value(History, item.get('history', History.UNKNOWN)),
            depth=int(item.get('depth', 0)),
            reliability=_enum_value(Reliability, item.get('reliability', Reliability.UNKNOWN)),
            durability=_enum_value(Durability, item.get('durability', Durability.UNKNOWN)),
            deadline=duration('deadline'),
            lifespan=duration('lifespan'),
            liveliness=_enum_value(Liveliness, item.get('liveliness', Liveliness.UNKNOWN)),
            liveliness_lease_duration=duration('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(
                item.get('avoid_ros_namespace_conventions', False)),
        ))
    return out


def as_profiles(qos: QosLike) -> List[QosProfile]:
    """
    Return the profiles of a profile, a list of them, YAML text (version 8 or 9) or None.

    None is one KEEP_LAST(10) RELIABLE VOLATILE profile (rclpy's default publisher QoS).
    """
    if qos is None:
        return [QosProfile()]
    if isinstance(qos, str):
        return parse_offered_qos_profiles(qos)
    if isinstance(qos, QosProfile):
        return [qos]
    return list(qos)


def qos_yaml(qos: QosLike, version: int = LATEST_VERSION) -> str:
    """
    Return offered_qos_profiles text in `version` for a profile, a list, text or None.

    Text of either version is parsed and written again in `version` (a version-8 bag being
    repaired gets version-9 QoS, as its new metadata says 9).
    """
    return offered_qos_profiles_yaml(as_profiles(qos), version)
