"""Bad input from issue 7 refused at load time (or only warned about), with file, row or key."""

import os
from pathlib import Path
import re
import warnings

import pytest
import yaml

from dualstage_common.cli import ros_param_arg
from dualstage_common.params import check_params_file, load_params_yaml, ParamError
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
    (b'/**: &a {ros__parameters: {t: *a}}\n', r'line 1: alias \*a refused')])
def test_params_files_that_crashed_the_loader(tmp_path, data, reason):
    path = tmp_path / 'bad.yaml'
    path.write_bytes(data)
    with pytest.raises(ParamError, match=reason) as info:
        Scenario.from_yaml(path)
    assert str(path) in str(info.value)


# -- issue 14.3: bounded, safe loading -------------------------------------------------------
# The 889-byte "billion laughs" of issue 14: nine levels of ten aliases, ~10^9 strings.
ALIAS_BOMB = ('/**:\n  ros__parameters:\n    a: &a ["lol","lol","lol","lol","lol","lol","lol",'
              '"lol","lol"]\n' + ''.join(
                  f'    {c}: &{c} [{",".join(["*" + p] * 9)}]\n'
                  for p, c in zip('abcdefgh', 'bcdefghi')))


def test_alias_bomb_is_refused_before_any_expansion(tmp_path):
    path = tmp_path / 'bomb.yaml'
    path.write_text(ALIAS_BOMB)
    assert len(ALIAS_BOMB) < 1000
    with pytest.raises(ParamError, match=r'line 4: alias \*a refused') as info:
        load_params_yaml(path)
    assert str(path) in str(info.value)
    with pytest.raises(ParamError, match='alias'):
        Scenario.from_yaml(path)


@pytest.mark.parametrize('text', [
    '/**:\n  ros__parameters:\n    base: &b {ts_s: 0.025}\n    timing:\n      <<: *b\n',
    '/**: &a\n  ros__parameters: *a\n'])
def test_merge_keys_and_recursive_aliases_are_refused(tmp_path, text):
    path = tmp_path / 'alias.yaml'
    path.write_text(text)
    with pytest.raises(ParamError, match='alias .* refused'):
        load_params_yaml(path)


def test_duplicate_key_is_refused_naming_the_key_and_both_lines(tmp_path):
    path, load = scenario_from(tmp_path, '    timing:\n      horizon_n: 40\n      nf: 25\n'
                                         '      horizon_n: 2\n')
    with pytest.raises(ParamError, match=r"duplicate key 'horizon_n' at line 6 \(first at "
                                         r'line 4\)') as info:
        load()
    assert str(path) in str(info.value)
    # a repeated section is a duplicate too
    path.write_text('/**:\n  ros__parameters: {}\n/**:\n  ros__parameters: {}\n')
    with pytest.raises(ParamError, match=r"duplicate key '/\*\*' at line 3 \(first at line 1"):
        load()


@pytest.mark.parametrize('value', ['0.0_1', '1_000', '010', '0x10', '1:30', '+0b1', '1_0.5e+3'])
def test_odd_numerals_are_refused_in_params(tmp_path, value):
    path, load = scenario_from(tmp_path, f'    governor:\n      delta_pos_m: {value}\n')
    with pytest.raises(ParamError, match=rf"line 4: '{re.escape(value)}' is not a plain "
                                         'decimal') as info:
        load()
    assert str(path) in str(info.value)


@pytest.mark.parametrize('value, plain', [('０.００３', '0.003'), ('３e-3', '3e-3')])
def test_full_width_digits_are_refused_in_params(tmp_path, value, plain):
    path, load = scenario_from(tmp_path, f'    governor:\n      delta_pos_m: {value}\n')
    with pytest.raises(ParamError, match=f"line 4: .*non-ASCII digits: write '{plain}'"):
        load()


def test_plain_numerals_and_the_exponent_form_are_numbers(tmp_path):
    # rcl reads 3e-3 as a double; PyYAML alone would have made it the string '3e-3'
    path, load = scenario_from(tmp_path, '    governor:\n      delta_pos_m: 3e-3\n'
                                         '      delta_vel_mps: 5.0E-2\n'
                                         '    timing:\n      horizon_n: 40\n')
    scenario = load()
    assert scenario.to_params()['governor.delta_pos_m'] == 0.003
    assert scenario.to_params()['governor.delta_vel_mps'] == 0.05
    assert load_params_yaml(path)['timing.horizon_n'] == 40


@pytest.mark.parametrize('cell', ['0.0_1', '１', '0.0１', '1_0', '0x1p-3', '٣'])
def test_odd_numerals_are_refused_in_patterns(tmp_path, cell):
    path = write(tmp_path, f'x,y\n0,0\n{cell},0.01\n')
    with pytest.raises(PatternError, match=r'row 3: x=.* is not (a plain decimal number|a '
                                           r'number)') as info:
        load_pattern_csv(path, reach_m=REACH)
    assert str(path) in str(info.value)


def fifo(tmp_path):
    path = tmp_path / 'pipe'
    os.mkfifo(path)
    return path


@pytest.mark.parametrize('make, kind', [
    (lambda tmp: Path('/dev/zero'), 'a character device'),
    (fifo, 'a FIFO'),
    (lambda tmp: tmp, 'a directory'),
])
def test_only_regular_files_are_read(tmp_path, make, kind):
    # each would hang (FIFO without writer) or run out of memory (/dev/zero) if it were read
    path = make(tmp_path)
    with pytest.raises(ParamError, match=f'params file is {kind}') as info:
        load_params_yaml(path)
    assert str(path) in str(info.value)
    with pytest.raises(PatternError, match=f'pattern file is {kind}'):
        load_pattern_csv(path, reach_m=REACH)
    with pytest.raises(ParamError, match=kind):
        check_params_file(path)


def test_files_over_the_size_cap_are_refused_from_their_size(tmp_path):
    from dualstage_common.input_files import PARAMS_MAX_BYTES, PATTERN_MAX_BYTES
    big = tmp_path / 'big'
    with open(big, 'wb') as stream:
        stream.truncate(PATTERN_MAX_BYTES + 1)  # sparse: no data written
    with pytest.raises(ParamError, match=rf'{PATTERN_MAX_BYTES + 1} bytes, over the '
                                         rf'{PARAMS_MAX_BYTES}-byte limit'):
        load_params_yaml(big)
    with pytest.raises(PatternError, match=rf'over the {PATTERN_MAX_BYTES}-byte limit'):
        load_pattern_csv(big)


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ParamError, match=r'missing.yaml: cannot read params file \(No such'):
        load_params_yaml(tmp_path / 'missing.yaml')
    with pytest.raises(PatternError, match=r'missing.csv: cannot read pattern file \(No such'):
        load_pattern_csv(tmp_path / 'missing.csv')


@pytest.mark.parametrize('data, reason', [
    (bytes(range(256)), 'not UTF-8 text .*a binary file'),
    (b'\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR', 'not UTF-8 text'),
    (b'/**:\n  ros__parameters:\n\x00\x00', 'binary data'),
    (b'', 'params file is empty'),
    (b'\n  \n# only a comment\n', 'params file is empty'),
])
def test_binary_and_empty_params_files_are_refused(tmp_path, data, reason):
    path = tmp_path / 'p.yaml'
    path.write_bytes(data)
    for load in (load_params_yaml, check_params_file, Scenario.from_yaml):
        with pytest.raises(ParamError, match=reason) as info:
            load(path)
        assert str(path) in str(info.value)


def test_check_params_file_accepts_node_sections(tmp_path):
    root = Path(__file__).resolve().parent.parent
    check_params_file(root / 'config' / 'default.yaml')
    path = tmp_path / 'node.yaml'
    path.write_text('mpc:\n  ros__parameters:\n    mpc:\n      solver: osqp\n')
    check_params_file(path)
    path.write_text('mpc:\n  parameters: {}\n')
    with pytest.raises(ParamError, match="section 'mpc' has no ros__parameters"):
        check_params_file(path)


@pytest.mark.parametrize('value', ['/tmp/a #b.csv', '/tmp/x: y.csv', 'true', '1e3', "it's",
                                   'a "q" \\ b', 'line\nbreak', '~', '', '[1]', 'ü ✓'])
def test_ros_param_arg_passes_any_string_through_yaml(value):
    name, text = ros_param_arg('pattern_file', value).split(':=', 1)
    assert name == 'pattern_file'
    assert yaml.safe_load(text) == value
