"""Tests of the ros2msg full definition text (rosbag2's MCAP schema data)."""

from pathlib import Path
import re

import pytest

from dualstage_bag import msg_definitions
from dualstage_bag.msg_definitions import (
    full_definition, MessageDefinitionError, parse_dependencies, schema_name,
    split_type_name, type_description_hash)

ROOT = Path(__file__).resolve().parent.parent
D = '=' * 80

TIME = 'int32 sec\nuint32 nanosec\n'
HEADER = 'builtin_interfaces/Time stamp\nstring frame_id\n'
INNER = 'int32 a\nbuiltin_interfaces/Time t\n'
SAMPLE = (
    '# Sample message for the bag tests.\n'
    'uint8 MODE_IDLE=0    # constant, not a field\n'
    'uint8 MODE_RUN=1\n'
    '\n'
    'std_msgs/Header header  # stamp: sim time of the sample\n'
    'uint64 step\n'
    'uint8 mode\n'
    'float64[2] position_m   # fixed array [m]\n'
    'float64[] values        # dynamic array\n'
    'string<=16 label        # bounded string\n'
    'Inner[<=3] inners       # bounded array, same-package bare form\n'
    'demo_msgs/Inner last    # qualified form\n'
)


def write_msgs(prefix: Path, files: dict) -> Path:
    """Write {'pkg/Type': text} as an install prefix (share/pkg/msg/Type.msg)."""
    for name, text in files.items():
        package, type_name = name.split('/')
        path = prefix / 'share' / package / 'msg' / f'{type_name}.msg'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text.encode('utf-8'))
    return prefix


@pytest.fixture
def prefix(tmp_path):
    """Return an install prefix holding demo_msgs, std_msgs/Header, builtin_interfaces/Time."""
    return write_msgs(tmp_path / 'install', {
        'builtin_interfaces/Time': TIME, 'std_msgs/Header': HEADER,
        'demo_msgs/Inner': INNER, 'demo_msgs/Sample': SAMPLE})


def test_nested_type_matches_hand_written_rosbag2_text(prefix):
    expected = (
        '# Sample message for the bag tests.\n'
        'uint8 MODE_IDLE=0    # constant, not a field\n'
        'uint8 MODE_RUN=1\n'
        '\n'
        'std_msgs/Header header  # stamp: sim time of the sample\n'
        'uint64 step\n'
        'uint8 mode\n'
        'float64[2] position_m   # fixed array [m]\n'
        'float64[] values        # dynamic array\n'
        'string<=16 label        # bounded string\n'
        'Inner[<=3] inners       # bounded array, same-package bare form\n'
        'demo_msgs/Inner last    # qualified form\n'
        '\n'
        '================================================================================\n'
        'MSG: demo_msgs/Inner\n'
        'int32 a\n'
        'builtin_interfaces/Time t\n'
        '\n'
        '================================================================================\n'
        'MSG: builtin_interfaces/Time\n'
        'int32 sec\n'
        'uint32 nanosec\n'
        '\n'
        '================================================================================\n'
        'MSG: std_msgs/Header\n'
        'builtin_interfaces/Time stamp\n'
        'string frame_id\n'
    )
    assert full_definition('demo_msgs/msg/Sample', [str(prefix)]) == expected
    assert full_definition('demo_msgs/Sample', [str(prefix)]) == expected


def test_sections_are_named_as_the_fields_spell_them(prefix):
    # rosbag2 Jazzy and Foxglove's parser: 'MSG: std_msgs/Header', never 'std_msgs/msg/Header'
    text = full_definition('demo_msgs/msg/Sample', [str(prefix)])
    sections = re.findall(r'^MSG: (.*)$', text, re.MULTILINE)
    assert sections == ['demo_msgs/Inner', 'builtin_interfaces/Time', 'std_msgs/Header']
    assert not any('/msg/' in name for name in sections)
    field_types = set(re.findall(r'^\s*([a-zA-Z0-9_]+/[a-zA-Z0-9_]+)[\[\s]', text, re.MULTILINE))
    assert set(sections) <= field_types


def test_each_dependency_once_depth_first(prefix):
    text = full_definition('demo_msgs/msg/Sample', [str(prefix)])
    assert text.count(f'{D}\nMSG: builtin_interfaces/Time\n') == 1
    assert text.count(D) == 3
    assert text.startswith(SAMPLE)


def _rosbag2_dependencies(text, package):
    """rosbag2's own regex (LocalMessageDefinitionSource), as the oracle."""
    primitive = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                 'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}
    deps = set()
    for match in re.finditer(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+', text):
        token = match.group(1)
        if token not in primitive:
            deps.add(token if '/' in token else f'{package}/{token}')
    return sorted(deps)


@pytest.mark.parametrize('name', ['Sample', 'Inner'])
def test_dependencies_equal_rosbag2_regex(prefix, name):
    text = {'Sample': SAMPLE, 'Inner': INNER}[name]
    assert parse_dependencies(text, 'demo_msgs', [str(prefix)]) == \
        _rosbag2_dependencies(text, 'demo_msgs')


def test_dependencies_of_the_project_messages_equal_rosbag2_regex():
    msg_dir = ROOT / 'dualstage_msgs' / 'msg'
    files = sorted(msg_dir.glob('*.msg'))
    if not files:
        pytest.skip('dualstage_msgs/msg not present')
    for path in files:
        text = path.read_text(encoding='utf-8')
        assert parse_dependencies(text, 'dualstage_msgs', [str(ROOT)]) == \
            _rosbag2_dependencies(text, 'dualstage_msgs'), path.name


def test_dependency_parsing_edge_cases(tmp_path):
    text = (
        '# Header in a comment: std_msgs/Fake x\n'
        '   # indented comment\n'
        'string NAME="a#b"  # constant\n'
        'wstring w\n'
        'wstring<=5 bw\n'
        'string<=5[<=2] names\n'
        'int32[] ints\n'
        'Header h\n'
        'geometry/Point[4] corners\n'
        'Point p\n'
    )
    assert parse_dependencies(text, 'pkg', [str(tmp_path)]) == [
        'geometry/Point', 'pkg/Point', 'std_msgs/Header']


def test_bare_header_prefers_own_package(tmp_path):
    prefix = write_msgs(tmp_path, {'pkg/Header': 'int8 own\n', 'pkg/Top': 'Header h\n'})
    assert parse_dependencies('Header h\n', 'pkg', [str(prefix)]) == ['pkg/Header']
    assert full_definition('pkg/msg/Top', [str(prefix)]) == (
        f'Header h\n\n{D}\nMSG: pkg/Header\nint8 own\n')


def test_file_read_verbatim(tmp_path):
    text = 'int32 a  \r\n# trailing spaces and CRLF kept\r\nint32 b'
    prefix = write_msgs(tmp_path, {'pkg/Raw': text})
    assert full_definition('pkg/msg/Raw', [str(prefix)]) == text


def test_first_search_path_wins_and_source_tree_layout(tmp_path):
    first = write_msgs(tmp_path / 'a', {'pkg/T': 'int8 first\n'})
    second = write_msgs(tmp_path / 'b', {'pkg/T': 'int8 second\n'})
    assert full_definition('pkg/msg/T', [str(first), str(second)]) == 'int8 first\n'
    source = tmp_path / 'src'
    (source / 'pkg' / 'msg').mkdir(parents=True)
    (source / 'pkg' / 'msg' / 'T.msg').write_text('int8 source\n')
    assert full_definition('pkg/msg/T', [str(source)]) == 'int8 source\n'


def test_default_search_paths_from_ament_prefix_path(prefix, tmp_path, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{tmp_path / "nothing"}:{prefix}')
    assert full_definition('demo_msgs/msg/Inner').startswith(INNER)


def test_missing_type_names_the_searched_paths(tmp_path):
    with pytest.raises(MessageDefinitionError, match='nothing_here'):
        full_definition('demo_msgs/msg/Missing', [str(tmp_path / 'nothing_here')])


def test_missing_dependency_is_an_error(tmp_path):
    prefix = write_msgs(tmp_path, {'pkg/T': 'other_pkg/Gone g\n'})
    with pytest.raises(MessageDefinitionError, match='other_pkg/msg/Gone'):
        full_definition('pkg/msg/T', [str(prefix)])


def test_embedded_std_types_when_no_install(tmp_path):
    text = full_definition('std_msgs/msg/Header', [str(tmp_path)])
    header = msg_definitions._EMBEDDED[('std_msgs', 'Header')]
    time = msg_definitions._EMBEDDED[('builtin_interfaces', 'Time')]
    assert text == f'{header}\n{D}\nMSG: builtin_interfaces/Time\n{time}'
    assert 'to the seconds component. \n' in time  # Jazzy's file has this trailing space
    assert type_description_hash('std_msgs/msg/Header', [str(tmp_path)]).startswith('RIHS01_')


def test_installed_file_beats_embedded(prefix):
    assert full_definition('std_msgs/msg/Header', [str(prefix)]) == (
        f'{HEADER}\n{D}\nMSG: builtin_interfaces/Time\n{TIME}')
    assert type_description_hash('std_msgs/msg/Header', [str(prefix)]) == ''


def test_type_hash_from_rosidl_json(prefix):
    json_path = prefix / 'share' / 'demo_msgs' / 'msg' / 'Inner.json'
    json_path.write_text('{"type_hashes": [{"type_name": "demo_msgs/msg/Inner", '
                         '"hash_string": "RIHS01_abc"}]}')
    assert type_description_hash('demo_msgs/msg/Inner', [str(prefix)]) == 'RIHS01_abc'


@pytest.mark.parametrize('bad', ['Sample', 'demo_msgs/srv/Sample', 'a/b/c/d', '1pkg/T', ''])
def test_bad_type_names(bad):
    with pytest.raises(MessageDefinitionError):
        split_type_name(bad)


def test_schema_name():
    assert schema_name('std_msgs/Header') == 'std_msgs/msg/Header'
    assert schema_name('std_msgs/msg/Header') == 'std_msgs/msg/Header'


def test_definitions_parse_with_mcap_ros2_and_rosbags(prefix):
    from mcap_ros2._dynamic import generate_dynamic
    from rosbags.typesys import get_types_from_msg

    text = full_definition('demo_msgs/msg/Sample', [str(prefix)])
    assert 'demo_msgs/msg/Sample' in generate_dynamic('demo_msgs/msg/Sample', text)
    types = get_types_from_msg(text, 'demo_msgs/msg/Sample')
    assert {'demo_msgs/msg/Sample', 'demo_msgs/msg/Inner', 'std_msgs/msg/Header',
            'builtin_interfaces/msg/Time'} <= set(types)


def test_project_messages_have_full_definitions():
    files = sorted((ROOT / 'dualstage_msgs' / 'msg').glob('*.msg'))
    if not files:
        pytest.skip('dualstage_msgs/msg not present')
    from mcap_ros2._dynamic import generate_dynamic

    for path in files:
        name = f'dualstage_msgs/msg/{path.stem}'
        text = full_definition(name, [str(ROOT)])
        assert text.startswith(path.read_text(encoding='utf-8'))
        assert name in generate_dynamic(name, text)


def test_embedded_std_types_equal_the_installed_ones():
    for package, name in (('std_msgs', 'Header'), ('builtin_interfaces', 'Time')):
        path = msg_definitions.find_msg_file(package, name)  # AMENT_PREFIX_PATH
        if path is None:
            pytest.skip('no ROS 2 install on AMENT_PREFIX_PATH (source env.sh)')
        assert path.read_bytes().decode('utf-8') == msg_definitions._EMBEDDED[(package, name)]
        assert type_description_hash(f'{package}/msg/{name}') == \
            msg_definitions._EMBEDDED_HASHES[(package, name)]
