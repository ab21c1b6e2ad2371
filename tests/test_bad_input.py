"""Bad input from issue 7 refused at load time (or only warned about), with file, row or key."""

from pathlib import Path
import warnings

import pytest

from dualstage_common.params import ParamError
from dualstage_common.pattern import load_pattern_csv, PatternError, PatternWarning
from dualstage_common.plant_config import TimingConfig
from dualstage_sim.scenario import Scenario

REACH = (0.26, 0.26)


def write(tmp_path, text, name='p.csv'):
    path = tmp_path / name
    path.write_text(text)
    return path


def scenario_from(tmp_path, body):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n' + body)
    return path, lambda: Scenario.from_yaml(path)


def test_one_point_is_refused(tmp_path):
    path = write(tmp_path, 'x,y\n0.01,0.02\n')
    with pytest.raises(PatternError, match='at least two targets, found 1') as info:
        load_pattern_csv(path, reach_m=REACH)
    assert str(path) in str(info.value)


def test_consecutive_duplicate_is_refused_with_its_row(tmp_path):
    path = write(tmp_path, 'x,y\n0,0\n0.01,0\n\n0.01,0\n')
    with pytest.raises(PatternError, match=r'row 5: duplicate of the previous target'):
        load_pattern_csv(path, reach_m=REACH)


def test_a_revisit_is_accepted_with_a_warning_naming_both_rows(tmp_path):
    path = write(tmp_path, 'x,y\n0,0\n0.01,0\n0,0\n0.01,0\n')
    with pytest.warns(PatternWarning, match='row 4 revisits row 2, row 5 revisits row 3') as rec:
        p = load_pattern_csv(path, reach_m=REACH)
    assert len(p) == 4 and str(path) in str(rec[0].message)


def test_millimetre_magnitudes_only_warn_without_a_reach(tmp_path):
    path = write(tmp_path, 'x,y\n0,0\n30,10\n-25,4\n')
    with pytest.warns(PatternWarning, match='look like millimetres'):
        p = load_pattern_csv(path)
    assert len(p) == 3
    with pytest.raises(PatternError, match='row 3: .*millimetres'):   # a reach still refuses
        load_pattern_csv(path, reach_m=REACH)


def test_metre_patterns_do_not_warn_about_units(tmp_path):
    root = Path(__file__).resolve().parent.parent / 'config' / 'patterns'
    paths = [write(tmp_path, 'x,y\n0,0\n0.01,0.2\n0.25,-0.1\n'), *sorted(root.glob('*.csv'))]
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter('always')
        for path in paths:
            load_pattern_csv(path, reach_m=REACH)
        load_pattern_csv(write(tmp_path, 'x,y\n0,0\n1,0\n-1,1\n', name='m.csv'))  # <= 1 m
    messages = [str(w.message) for w in rec]
    # irregular.csv returns to its origin once (row 10): a revisit, not a units problem.
    assert messages == [f'{root / "irregular.csv"}: 1 revisited target(s): row 10 revisits '
                        'row 2'], messages


@pytest.mark.parametrize('data, reason', [
    (b'x,y\n0,0\n\xff,1\n', 'row 3: not UTF-8'),
    (b'x,y\n0,0\n' + b'1' * 200000 + b',0\n', 'row 3: not valid CSV'),
    (b'x,x,y\n0,0,0\n1,1,1\n', 'row 1: repeated column'),
])
def test_undecodable_and_malformed_files_name_the_row(tmp_path, data, reason):
    path = tmp_path / 'bad.csv'
    path.write_bytes(data)
    with pytest.raises(PatternError, match=reason) as info:
        load_pattern_csv(path, reach_m=REACH)
    assert str(path) in str(info.value)


def test_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / 'bom.csv'
    path.write_bytes('\ufeffx,y\n0,0\n0.01,0\n'.encode())
    assert len(load_pattern_csv(path, reach_m=REACH)) == 2


def test_delta_pos_at_or_above_the_fine_stroke_is_refused(tmp_path):
    for delta in (0.01, 0.02, 0.009):   # d_max,f = 0.01; d = d_max,f - margin = 8.44 mm
        path, load = scenario_from(tmp_path, f'    governor:\n      delta_pos_m: {delta}\n')
        with pytest.raises(ParamError, match='governor.delta_pos_m') as info:
            load()
        assert str(path) in str(info.value) and 'fine.x.stroke_m' in str(info.value)
    path, load = scenario_from(tmp_path, '    governor:\n      delta_pos_m: 0.008\n')
    assert load().governor.delta_pos_m == 0.008


def test_fine_stroke_below_delta_pos_is_refused(tmp_path):
    path, load = scenario_from(tmp_path, '    fine:\n      y:\n        stroke_m: 0.003\n')
    with pytest.raises(ParamError, match=r'governor.delta_pos_m \(0.003\).*fine.y.stroke_m'):
        load()


@pytest.mark.parametrize('body, key, reason', [
    ('    timing:\n      horizon_n: 0\n', 'timing.horizon_n', 'must be >= 1'),
    ('    timing:\n      nf: 0\n', 'timing.nf', 'must be >= 1'),
    ('    timing:\n      nf: 2.5\n', 'timing.nf', 'expected an integer'),
    ('    timing:\n      ts_s: 0.0\n', 'timing.ts_s', 'must be > 0'),
    ('    coarse:\n      x:\n        u_max_nm: 0.0\n', 'coarse.x.u_max_nm', 'must be > 0'),
    ('    coarse:\n      y:\n        stroke_m: -0.1\n', 'coarse.y.stroke_m', 'must be > 0'),
    ('    coarse:\n      x:\n        v_max_mps: 0.0\n', 'coarse.x.v_max_mps', 'must be > 0'),
    ('    fine:\n      x:\n        stroke_m: 0.0\n', 'fine.x.stroke_m', 'must be > 0'),
    ('    fine:\n      y:\n        v_max_mps: -3.0\n', 'fine.y.v_max_mps', 'must be > 0'),
    ('    fine:\n      x:\n        a_max_mps2: 0.0\n', 'fine.x.a_max_mps2', 'must be > 0'),
    ('    governor:\n      delta_vel_mps: 0.0\n', 'governor.delta_vel_mps', 'must be > 0'),
    ('    governor:\n      delta_pos_m: -0.001\n', 'governor.delta_pos_m', 'must be > 0'),
    ('    timing:\n      ts_s: 1' + '0' * 400 + '\n', 'timing.ts_s', 'must be finite'),
    ('    mpc:\n      q4: 1.0\n', 'mpc.q4', 'unknown parameter'),
])
def test_bad_parameters_are_refused_with_file_and_key(tmp_path, body, key, reason):
    path, load = scenario_from(tmp_path, body)
    with pytest.raises(ParamError, match=reason) as info:
        load()
    assert str(path) in str(info.value) and key in str(info.value)


def test_ts_is_a_multiple_of_tf_by_construction():
    timing = TimingConfig(ts_s=0.025, nf=25)
    assert timing.tf_s * timing.nf == pytest.approx(timing.ts_s, rel=1e-15)
    assert 'tf_s' not in Scenario.keys() and 'timing.tf_s' not in Scenario.keys()


@pytest.mark.parametrize('data, reason', [
    (b'\xff\xfe\x00', 'not UTF-8'), (b'/**:\n  ros__parameters:\n    d: 2001-02-30\n',
                                     'not valid YAML'),
    (b'/**: &a {ros__parameters: {t: *a}}\n', 'nesting too deep')])
def test_params_files_that_crashed_the_loader(tmp_path, data, reason):
    path = tmp_path / 'bad.yaml'
    path.write_bytes(data)
    with pytest.raises(ParamError, match=reason) as info:
        Scenario.from_yaml(path)
    assert str(path) in str(info.value)
