"""Tests for dualstage_sim.scenario and dualstage_sim.config: one YAML, every key, no typos."""

from pathlib import Path
import re

import pytest

from dualstage_common.params import load_params_yaml, ParamError
from dualstage_common.pattern import PatternError
from dualstage_sim.config import SimConfig
from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / 'config' / 'default.yaml'


def test_default_yaml_sets_every_parameter_exactly_once():
    flat = load_params_yaml(DEFAULT)
    assert sorted(flat) == sorted(Scenario.keys())
    assert len(Scenario.keys()) == len(set(Scenario.keys()))


def test_every_parameter_in_default_yaml_has_a_unit_comment():
    leaf = re.compile(r'^\s*([a-z_0-9]+):\s*(\S[^#]*?)\s*(#.*)?$')
    checked = 0
    for number, line in enumerate(DEFAULT.read_text().splitlines(), start=1):
        m = leaf.match(line)
        if not m or m.group(2).startswith('#'):
            continue
        checked += 1
        comment = m.group(3) or ''
        assert re.search(r'\[[^\]]*\]|as x\.|lockstep|osqp|bisect', comment), \
            f'default.yaml line {number}: no unit/reason comment: {line.strip()}'
    assert checked == len(Scenario.keys())


def test_default_scenario_matches_the_yaml_values():
    s = Scenario.from_yaml(DEFAULT)
    flat = load_params_yaml(DEFAULT)
    for key, value in s.to_params().items():
        assert flat[key] == value, key
    assert s.source == str(DEFAULT)
    assert Scenario.from_params(s.to_params()) == s


def test_unknown_key_is_refused_with_file_and_key(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    mpc:\n      q3: 1.0\n    sim:\n'
                    '      substep: 2\n')
    with pytest.raises(ParamError) as info:
        Scenario.from_yaml(path)
    message = str(info.value)
    assert str(path) in message and 'mpc.q3' in message and 'sim.substep' in message


@pytest.mark.parametrize('group, key, value, reason', [
    ('sim', 'substeps', '0', 'must be >= 1'),
    ('sim', 'mode', 'fast', 'is not one of'),
    ('fine_pid', 'kp', '-0.1', 'must be >= 0'),
    ('timing', 'nf', '0', 'must be >= 1')])
def test_bad_values_are_refused_with_file_and_key(tmp_path, group, key, value, reason):
    path = tmp_path / 'p.yaml'
    path.write_text(f'/**:\n  ros__parameters:\n    {group}:\n      {key}: {value}\n')
    with pytest.raises(ParamError, match=reason) as info:
        Scenario.from_yaml(path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_missing_keys_take_the_defaults():
    s = Scenario.defaults()
    assert s.sim == SimConfig()
    assert s.plant.timing.nf == 25


def test_pattern_outside_the_machine_reach_is_refused(tmp_path):
    s = Scenario.from_yaml(DEFAULT)
    reach = s.reach_m
    stroke = s.plant.coarse.x.stroke_m
    assert reach == pytest.approx((stroke - s.governor.delta_pos_m,) * 2)
    assert reach[0] < stroke + s.plant.fine.x.stroke_m
    path = tmp_path / 'far.csv'
    path.write_text(f'x,y\n0,0\n{reach[0] * 1.01},0\n')
    with pytest.raises(PatternError, match='row 3') as info:
        s.load_pattern(path)
    assert str(path) in str(info.value)
    assert len(s.load_pattern(ROOT / 'config' / 'patterns' / 'grid.csv')) > 10
