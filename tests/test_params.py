"""Tests for dualstage_common.params and dualstage_common.plant_config."""

import dataclasses
import math

import pytest

from dualstage_common.params import config_from_params, config_to_params, describe, flatten
from dualstage_common.params import load_params_yaml, ParamError, reject_unknown
from dualstage_common.plant_config import CoarseAxisConfig, FineAxisConfig, PlantConfig
from dualstage_common.plant_config import TimingConfig


def write(tmp_path, text):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return path


def test_yaml_sections_flatten_and_node_section_overrides(tmp_path):
    path = write(tmp_path, '/**:\n  ros__parameters:\n    timing:\n      nf: 10\n'
                 '    coarse:\n      x:\n        u_max_nm: 0.4\n'
                 'mpc:\n  ros__parameters:\n    timing:\n      nf: 20\n')
    assert load_params_yaml(path) == {'timing.nf': 10, 'coarse.x.u_max_nm': 0.4}
    assert load_params_yaml(path, 'mpc')['timing.nf'] == 20
    assert load_params_yaml(path, '/mpc')['timing.nf'] == 20


@pytest.mark.parametrize('text, reason', [
    ('a: [1, 2\n', 'not valid YAML'),
    ('- 1\n', 'expected a mapping'),
    ('other:\n  ros__parameters: {}\n', 'no "/\\*\\*" section'),
    ('/**:\n  params: {}\n', 'no ros__parameters')])
def test_bad_yaml_files_are_refused_with_the_file_name(tmp_path, text, reason):
    path = write(tmp_path, text)
    with pytest.raises(ParamError, match=reason) as info:
        load_params_yaml(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ParamError, match='cannot read'):
        load_params_yaml(tmp_path / 'none.yaml')


def test_flatten_nested():
    assert flatten({'a': {'b': 1, 'c': {'d': 2}}, 'e': 3}) == {'a.b': 1, 'a.c.d': 2, 'e': 3}


def test_config_from_params_defaults_types_and_ranges():
    c = config_from_params(CoarseAxisConfig, {'coarse.x.u_max_nm': 1}, 'coarse.x.', 'f.yaml')
    assert c.u_max_nm == 1.0 and isinstance(c.u_max_nm, float)
    assert c.stroke_m == CoarseAxisConfig().stroke_m
    for bad, reason in ((-1.0, 'must be > 0'), ('1', 'expected a number'),
                        (True, 'expected a number'), (math.nan, 'must be finite')):
        with pytest.raises(ParamError, match=reason) as info:
            config_from_params(CoarseAxisConfig, {'coarse.x.u_max_nm': bad}, 'coarse.x.',
                               'f.yaml')
        assert 'f.yaml' in str(info.value) and 'u_max_nm' in str(info.value)
    with pytest.raises(ParamError, match='expected an integer'):
        TimingConfig(nf=2.5)
    with pytest.raises(ParamError, match='must be <= 1000'):
        TimingConfig(nf=1001)


def test_reject_unknown_lists_every_unknown_key():
    known = ['a.b', 'c']
    reject_unknown({'a.b': 1, 'use_sim_time': True}, known, 'src')
    with pytest.raises(ParamError, match='src: unknown parameter\\(s\\): a.x, z'):
        reject_unknown({'a.b': 1, 'z': 0, 'a.x': 2}, known, 'src')


def test_plant_config_round_trip_and_keys():
    flat = {'timing.ts_s': 0.02, 'coarse.y.inertia_kg': 12.0, 'fine.x.stroke_m': 0.008}
    plant = PlantConfig.from_params(flat, 'f.yaml')
    assert plant.timing.ts_s == 0.02 and plant.coarse.y.inertia_kg == 12.0
    assert plant.fine.x.stroke_m == 0.008 and plant.fine.y.stroke_m == 0.01
    keys = PlantConfig.keys()
    assert len(keys) == len(set(keys)) == 3 + 2 * (6 + 5)
    assert set(config_to_params(plant.coarse.y, 'coarse.y.')) <= set(keys)
    assert [row[0] for row in describe(FineAxisConfig)] == [
        f.name for f in dataclasses.fields(FineAxisConfig)]


def test_plant_config_derived_limits():
    plant = PlantConfig.from_params({})
    c, f, t = plant.coarse.x, plant.fine.x, plant.timing
    assert t.tf_s == pytest.approx(t.ts_s / t.nf)
    bound = (c.gain_n_per_nm * c.u_max_nm + c.damping_nspm * c.v_max_mps) / c.inertia_kg
    assert c.accel_bound_mps2 == pytest.approx(bound)
    assert plant.intersample_margin_m('x') == pytest.approx(bound * t.ts_s ** 2 / 8)
    assert plant.ref_v_max_mps('y') == pytest.approx(f.v_max_mps - c.v_max_mps)
    assert plant.ref_a_max_mps2('x') == pytest.approx(f.a_max_mps2 - bound)


@pytest.mark.parametrize('flat, reason', [
    ({'fine.x.v_max_mps': 0.9}, 'must exceed coarse.x.v_max_mps'),
    ({'fine.y.a_max_mps2': 5.0}, 'must exceed the coarse acceleration bound'),
    ({'fine.x.stroke_m': 0.0005}, 'below the inter-sample margin'),
    ({'coarse.x.inertia_kg': 0.0}, 'must be > 0')])
def test_plant_config_cross_checks(flat, reason):
    with pytest.raises(ParamError, match=reason) as info:
        PlantConfig.from_params(flat, 'f.yaml')
    assert str(info.value).startswith('f.yaml')
