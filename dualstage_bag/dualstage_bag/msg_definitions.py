"""Full ros2msg definition text of a message type, as rosbag2 stores it in an MCAP schema."""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple

# Field types that are not messages (rosidl_adapter's list; rosbag2 omits 'wstring').
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})
DELIMITER = '=' * 80
MAX_DEPTH = 50  # as rosbag2's LocalMessageDefinitionSource

_BOUNDED_STRING = re.compile(r'^w?string<=\d+$')
_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')

# Used only when a definition is found in no search path (a machine without a ROS install,
# e.g. the offline simulator). Byte-identical to the files ROS 2 Jazzy installs
# (std_msgs 5.3.6, builtin_interfaces 2.0.3), including comments and the trailing space.
_EMBEDDED: Dict[Tuple[str, str], str] = {
    ('std_msgs', 'Header'): (
        '# Standard metadata for higher-level stamped data types.\n'
        '# This is generally used to communicate timestamped data\n'
        '# in a particular coordinate frame.\n'
        '\n'
        '# Two-integer timestamp that is expressed as seconds and nanoseconds.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Transform frame with which this data is associated.\n'
        'string frame_id\n'),
    ('builtin_interfaces', 'Time'): (
        '# This message communicates ROS Time defined here:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds'
        ' component. \n'
        '# e.g.\n'
        '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n'),
}
_EMBEDDED_HASHES = {
    ('std_msgs', 'Header'):
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01',
    ('builtin_interfaces', 'Time'):
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197',
}


class MessageDefinitionError(LookupError):
    """A message type name is malformed or its .msg file cannot be found."""


def split_type_name(type_name: str) -> Tuple[str, str]:
    """
    Return (package, Type) of 'pkg/Type' or 'pkg/msg/Type'.

    Only the 'msg' interface namespace is supported (services and actions are not recorded).
    """
    match = _TYPE_NAME.match(type_name)
    if match is None or (match.group(2) not in (None, 'msg')):
        raise MessageDefinitionError(
            f"type name {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'")
    return match.group(1), match.group(3)


def schema_name(type_name: str) -> str:
    """Return the MCAP schema name 'pkg/msg/Type' of 'pkg/Type' or 'pkg/msg/Type'."""
    package, name = split_type_name(type_name)
    return f'{package}/msg/{name}'


def default_search_paths() -> List[str]:
    """Return the install prefixes of AMENT_PREFIX_PATH, in order."""
    return [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def _candidates(package: str, name: str, search_paths: Iterable[str]) -> List[Path]:
    out = []
    for base in search_paths:
        base_path = Path(base)
        out.append(base_path / 'share' / package / 'msg' / f'{name}.msg')  # install prefix
        out.append(base_path / package / 'msg' / f'{name}.msg')  # source tree root
    return out


def find_msg_file(package: str, name: str,
                  search_paths: Optional[Sequence[str]] = None) -> Optional[Path]:
    """
    Return the .msg file of package/Type, or None.

    Each search path is an install prefix (`<p>/share/<pkg>/msg/<Type>.msg`) or a directory
    holding package source folders (`<p>/<pkg>/msg/<Type>.msg`); the first hit wins.
    """
    paths = default_search_paths() if search_paths is None else search_paths
    for candidate in _candidates(package, name, paths):
        if candidate.is_file():
            return candidate
    return None


def load_msg_text(package: str, name: str,
                  search_paths: Optional[Sequence[str]] = None) -> str:
    """Return the verbatim text of package/msg/Type.msg (embedded fallback for std types)."""
    path = find_msg_file(package, name, search_paths)
    if path is not None:
        # newline='' keeps the bytes as they are, like rosbag2's std::ifstream.
        with open(path, encoding='utf-8', newline='') as stream:
            return stream.read()
    if (package, name) in _EMBEDDED:
        return _EMBEDDED[(package, name)]
    paths = default_search_paths() if search_paths is None else list(search_paths)
    searched = paths or 'no path'
    raise MessageDefinitionError(
        f'no definition of {package}/msg/{name}: searched {searched} '
        '(set AMENT_PREFIX_PATH or pass search_paths)')


def _field_base_type(line: str) -> Optional[str]:
    """Return the base type token of a field or constant line, or None for blank/comments."""
    stripped = line.strip()
    if not stripped or stripped.startswith('#'):
        return None
    token = stripped.split(None, 1)[0]
    bracket = token.find('[')
    if bracket >= 0:
        token = token[:bracket]
    return token


def parse_dependencies(text: str, package: str,
                       search_paths: Optional[Sequence[str]] = None) -> List[str]:
    """
    Return the message types that fields of `text` refer to, sorted, each once.

    Names are as written ('pkg/Type'); a bare 'Type' is in the same package, as in rosidl,
    except that a bare 'Header' with no such file in the package means 'std_msgs/Header'
    (the ROS 1 convention). The order is rosbag2's: byte-wise sorted (its std::set).
    """
    deps: Set[str] = set()
    for line in text.splitlines():
        token = _field_base_type(line)
        if token is None or token in PRIMITIVE_TYPES or _BOUNDED_STRING.match(token):
            continue
        if '/' in token:
            deps.add(token)
        elif token == 'Header' and find_msg_file(package, 'Header', search_paths) is None:
            deps.add('std_msgs/Header')
        else:
            deps.add(f'{package}/{token}')
    return sorted(deps)


def full_definition(type_name: str, search_paths: Optional[Sequence[str]] = None) -> str:
    """
    Return the ros2msg schema text of `type_name` as rosbag2 (Jazzy) writes it to MCAP.

    The type's .msg text verbatim, then for each dependency, depth first, each once (sorted
    per message, as rosbag2 does), a newline, a line of 80 '=', a line 'MSG: pkg/Type' and
    the dependency's text. The dependency is named exactly as the field spells it
    ('std_msgs/Header', not 'std_msgs/msg/Header'), as rosbag2 Jazzy's
    LocalMessageDefinitionSource does: Foxglove's parser (@foxglove/rosmsg) looks a field's
    type up by that spelling and rejects a schema whose section names differ.
    """
    root = split_type_name(type_name)
    seen: Set[Tuple[str, str]] = set()

    def append_recursive(package: str, name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageDefinitionError(
                f'reached max recursion depth resolving definition of {type_name}')
        text = load_msg_text(package, name, search_paths)
        parts = [text]
        for dep in parse_dependencies(text, package, search_paths):
            key = split_type_name(dep)
            if key in seen:
                continue
            seen.add(key)
            parts.append(f'\n{DELIMITER}\nMSG: {dep}\n')
            parts.append(append_recursive(key[0], key[1], depth - 1))
        return ''.join(parts)

    return append_recursive(root[0], root[1], MAX_DEPTH)


def type_description_hash(type_name: str,
                          search_paths: Optional[Sequence[str]] = None) -> str:
    """
    Return the RIHS01 type hash from rosidl's `share/<pkg>/msg/<Type>.json`, or ''.

    rosbag2 stores it as the channel metadata 'topic_type_hash' and in metadata.yaml; it is
    informative only (empty is valid).
    """
    package, name = split_type_name(type_name)
    paths = default_search_paths() if search_paths is None else search_paths
    full = f'{package}/msg/{name}'
    for base in paths:
        json_path = Path(base) / 'share' / package / 'msg' / f'{name}.json'
        if not json_path.is_file():
            continue
        try:
            hashes = json.loads(json_path.read_text(encoding='utf-8')).get('type_hashes', [])
        except (OSError, ValueError):
            continue
        for entry in hashes:
            if entry.get('type_name') == full:
                return str(entry.get('hash_string', ''))
    if find_msg_file(package, name, search_paths) is None:
        return _EMBEDDED_HASHES.get((package, name), '')
    return ''
