"""rosbag2's `offered_qos_profiles` YAML (Jazzy, bag format version 8) without rclpy."""

from __future__ import annotations

from dataclasses import dataclass
import enum
from typing import Any, Dict, List, Sequence, Union

import yaml

# rmw_time_t that rmw implementations report (and rosbag2 Jazzy records) for "infinite":
# RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}. rosbag2 also reads the Foxy-era
# Fast DDS value {2147483647 s, 4294967295 ns} as infinite, but no longer writes it.
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807
FOXY_FASTRTPS_INFINITE = (2147483647, 4294967295)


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
        return ((self.sec, self.nsec) == (INFINITE_SEC, INFINITE_NSEC)
                or (self.sec, self.nsec) == FOXY_FASTRTPS_INFINITE)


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

    def to_dict(self) -> Dict[str, Any]:
        """Return the rosbag2 v8 mapping: integer enums, {sec, nsec} durations, in its order."""
        def duration(d: Duration) -> Dict[str, int]:
            return {'sec': int(d.sec), 'nsec': int(d.nsec)}

        return {
            'history': int(self.history),
            'depth': int(self.depth),
            'reliability': int(self.reliability),
            'durability': int(self.durability),
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': int(self.liveliness),
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }


QosLike = Union[QosProfile, Sequence[QosProfile], str, None]


def offered_qos_profiles_yaml(profiles: Union[QosProfile, Sequence[QosProfile]]) -> str:
    """
    Return the YAML text rosbag2 stores for a topic's offered QoS profiles.

    The same block-style sequence yaml-cpp's YAML::Dump emits (keys in rosbag2's order, no
    trailing newline); an empty list is '[]'.
    """
    if isinstance(profiles, QosProfile):
        profiles = [profiles]
    if not profiles:
        return '[]'
    lines: List[str] = []
    for profile in profiles:
        entries = list(profile.to_dict().items())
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
        # bag format 9 (newer distros) writes lower-case names
        return int(enum_cls[value.upper()])
    return int(enum_cls(int(value)))


def parse_offered_qos_profiles(text: Union[str, List[Dict[str, Any]], None]) -> List[QosProfile]:
    """Parse offered_qos_profiles (v8 integer enums or v9 names; YAML text or list)."""
    if text is None or text == '':
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f'offered_qos_profiles is not a YAML list: {text!r}')
    out = []
    for item in items:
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


def qos_yaml(qos: QosLike) -> str:
    """Return offered_qos_profiles text for a profile, a list of them, ready text or None."""
    if qos is None:
        return offered_qos_profiles_yaml([QosProfile()])
    if isinstance(qos, str):
        parse_offered_qos_profiles(qos)  # validate
        return qos
    return offered_qos_profiles_yaml(qos)
