"""The Foxglove layout of config/: every path it plots exists in a recording, limits as params."""

from __future__ import annotations

import json
import math
from numbers import Real
from pathlib import Path
import re
import sys

import pytest

from dualstage_bag import bag_reader
from dualstage_common import topics
from dualstage_common.params import load_params_yaml

ROOT = Path(__file__).resolve().parent.parent
LAYOUT = ROOT / 'config' / 'foxglove_layout.json'
PARAMS = ROOT / 'config' / 'default.yaml'
_STEP = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)')


def load_layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding='utf-8'))


def message_paths(layout: dict) -> list[tuple[str, str, str]]:
    """Return (panel id, kind, path) of every message path in the layout (no number lines)."""
    out = []
    for panel_id, config in layout['configById'].items():
        for entry in config.get('paths', []):
            if not is_number(entry['value']):
                out.append((panel_id, 'series', entry['value']))
        if 'xAxisPath' in config:
            out.append((panel_id, 'series', config['xAxisPath']['value']))
        if 'topicPath' in config:
            out.append((panel_id, 'topic', config['topicPath']))
    return out


def is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def resolve(path: str, samples: dict[str, object]):
    """Return the value a message path names in the sample messages, or raise LookupError."""
    topic = next((t for t in samples if path == t or path.startswith(t + '.')), None)
    if topic is None:
        raise LookupError(f'{path}: no such topic in the recording')
    value = samples[topic]
    rest = path[len(topic) + 1:]
    for step in rest.split('.') if rest else []:
        match = _STEP.fullmatch(step)
        if match is None or not hasattr(value, match.group(1)):
            raise LookupError(f'{path}: no field {step!r} in {type(value).__name__}')
        value = getattr(value, match.group(1))
        for index in re.findall(r'\[(\d+)\]', match.group(2)):
            if int(index) >= len(value):
                raise LookupError(f'{path}: index {index} beyond {len(value)} values')
            value = value[int(index)]
    return value


@pytest.fixture(scope='module')
def samples(tmp_path_factory):
    """Return message 3 of every topic of a recording (its own schemas; 3-long arrays)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_foxglove_decode import write_every_type
    path = tmp_path_factory.mktemp('layout') / 'every_type.mcap'
    write_every_type(path)
    by_topic: dict[str, list] = {}
    for item in bag_reader.decode(path):
        by_topic.setdefault(item.topic, []).append(item.message)
    assert set(by_topic) == set(topics.TOPIC_TYPES)
    return {topic: messages[3] for topic, messages in by_topic.items()}


def test_every_layout_path_exists_in_the_recording(samples):
    paths = message_paths(load_layout())
    assert len(paths) > 30
    for panel_id, kind, path in paths:
        value = resolve(path, samples)
        if kind == 'series':  # a plotted value is a number (or a bool)
            assert isinstance(value, (Real, bool)), f'{panel_id}: {path} is {type(value)}'


@pytest.mark.parametrize('path', ['/dualstage/state.coarse_pos_z_m', '/dualstage/stat.step',
                                  '/dualstage/ref.position_m[2]', '/dualstage/ref.positon_m[0]'])
def test_a_wrong_path_is_found(samples, path):
    with pytest.raises(LookupError):
        resolve(path, samples)


def test_the_layout_covers_the_papers_figures():
    layout = load_layout()
    titles = [tab['title'] for tab in layout['configById']['Tab!figures']['tabs']]
    assert titles == ['Fig. 7 XY path', 'Figs. 8-9 tracking', 'Fine stroke',
                      'Figs. 10-11 coarse limits', 'Events']
    xy = layout['configById']['Plot!xy_coarse']
    assert xy['xAxisVal'] == 'custom'
    assert xy['xAxisPath']['value'] == '/dualstage/state.coarse_pos_x_m'
    assert layout['configById']['Table!events']['topicPath'] == topics.EVENTS
    assert layout['configById']['Table!arrivals']['topicPath'] == topics.ARRIVALS


def test_limit_lines_are_the_limits_of_the_params():
    flat = load_params_yaml(PARAMS)
    config = load_layout()['configById']
    expected = {}
    for axis in 'xy':
        expected[f'Plot!fine_stroke_{axis}'] = flat[f'fine.{axis}.stroke_m']
        expected[f'Plot!fine_speed_{axis}'] = flat[f'fine.{axis}.v_max_mps']
        expected[f'Plot!coarse_pos_{axis}'] = flat[f'coarse.{axis}.stroke_m']
        expected[f'Plot!coarse_vel_{axis}'] = flat[f'coarse.{axis}.v_max_mps']
        expected[f'Plot!coarse_torque_{axis}'] = flat[f'coarse.{axis}.u_max_nm']
    for panel_id, bound in expected.items():
        lines = sorted(float(p['value']) for p in config[panel_id]['paths']
                       if is_number(p['value']))
        assert lines == [-bound, bound], panel_id
        assert all(math.isfinite(v) for v in lines)


def test_every_panel_is_placed_once_and_defined():
    layout = load_layout()
    config = layout['configById']
    placed: list[str] = []

    def walk(node):
        if isinstance(node, str):
            placed.append(node)
            if node.startswith('Tab!'):
                for tab in config[node]['tabs']:
                    walk(tab['layout'])
        else:
            assert node['direction'] in ('row', 'column')
            walk(node['first'])
            walk(node['second'])

    walk(layout['layout'])
    assert sorted(placed) == sorted(config)
    assert all(re.fullmatch(r'[A-Za-z]+![a-z0-9_]+', panel_id) for panel_id in config)


def test_layout_file_is_what_the_params_give():
    sys.path.insert(0, str(ROOT / 'tools'))
    from make_foxglove_layout import layout_text
    assert LAYOUT.read_text(encoding='utf-8') == layout_text(PARAMS), \
        'config/foxglove_layout.json is out of date: run tools/make_foxglove_layout.py'
