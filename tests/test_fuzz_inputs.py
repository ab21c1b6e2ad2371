"""
Fuzz the pattern CSV and params YAML loaders: a valid object or a PatternError/ParamError.

Deterministic (derandomize=True): the same examples every run. Any exception other than the
loaders' own (both ValueError subclasses naming the file) is a crash to fix in the loader.
"""

import math
import warnings

from hypothesis import HealthCheck, given, settings, strategies as st
import numpy as np
import yaml

from budget import examples
from dualstage_common.params import load_params_yaml, ParamError
from dualstage_common.pattern import load_pattern_csv, Pattern, PatternError
from dualstage_sim.scenario import Scenario

REACH = (0.26, 0.26)
FUZZ = settings(derandomize=True, max_examples=examples(150, 25), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-0.3, 0.3).map(repr),
    st.integers(-10 ** 30, 10 ** 30).map(str),
    st.sampled_from(['', ' ', 'nan', 'NaN', '-inf', 'inf', '1e400', '-1e-400', '0x10', '1_0',
                     '"0.1"', '"', '"a,b"', '\x00', 'abc', '1,2', '9' * 400, '\ufeff0']),
    st.text(max_size=8))
HEADERS = st.lists(st.sampled_from(['x', 'y', 'dwell_s', ' X ', 'Y', 'z', '', 'x ', 'dwell']),
                   min_size=0, max_size=4)
ROWS = st.lists(st.lists(CELLS, min_size=0, max_size=4), min_size=0, max_size=12)


def load_pattern(path):
    """Load with warnings recorded; return the pattern or the PatternError."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        try:
            return load_pattern_csv(path, reach_m=REACH)
        except PatternError as exc:
            return exc


def check_pattern_outcome(outcome, path):
    if isinstance(outcome, PatternError):
        message = str(outcome)
        assert message.startswith(str(path)), message
        return
    assert isinstance(outcome, Pattern)
    assert len(outcome) >= 2
    assert np.all(np.isfinite(outcome.targets_m)) and np.all(outcome.dwell_s >= 0)
    assert np.all(np.abs(outcome.targets_m) <= REACH)


@FUZZ
@given(data=st.binary(max_size=300))
def test_pattern_loader_survives_random_bytes(tmp_path, data):
    path = tmp_path / 'bytes.csv'
    path.write_bytes(data)
    check_pattern_outcome(load_pattern(path), path)


@FUZZ
@given(header=HEADERS, rows=ROWS, sep=st.sampled_from(['\n', '\r\n', '\n\n', '\r']))
def test_pattern_loader_survives_csv_like_text(tmp_path, header, rows, sep):
    path = tmp_path / 'text.csv'
    path.write_text(sep.join([','.join(header)] + [','.join(r) for r in rows]) + sep,
                    encoding='utf-8', errors='surrogatepass')
    outcome = load_pattern(path)
    check_pattern_outcome(outcome, path)
    if isinstance(outcome, PatternError) and 'row ' not in str(outcome):
        # Only whole-file refusals may omit the row.
        assert any(k in str(outcome) for k in ('empty', 'at least two targets')), outcome


@FUZZ
@given(header=st.sampled_from(['x,y', 'x,y,dwell_s', 'y,x', 'dwell_s,y,x']),
       rows=st.lists(st.tuples(CELLS, CELLS, CELLS), min_size=0, max_size=10))
def test_pattern_refusals_name_the_row(tmp_path, header, rows):
    ncol = header.count(',') + 1
    path = tmp_path / 'rows.csv'
    path.write_text(header + '\n' + ''.join(','.join(r[:ncol]) + '\n' for r in rows),
                    encoding='utf-8', errors='surrogatepass')
    outcome = load_pattern(path)
    check_pattern_outcome(outcome, path)
    if isinstance(outcome, PatternError):
        message = str(outcome)
        assert 'row ' in message or 'at least two targets' in message, message


SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-10 ** 400, 10 ** 400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
    st.sampled_from(['osqp', 'pqp', 'bisect', 'paper', 'lockstep', 'realtime', '1e-3']))
KEYS = st.one_of(st.sampled_from(sorted({k.split('.')[-1] for k in Scenario.keys()})),
                 st.sampled_from(['timing', 'coarse', 'fine', 'governor', 'mpc', 'fine_pid',
                                  'sim', 'x', 'y', 'use_sim_time']),
                 st.text(max_size=5), st.integers(-3, 3))
TREES = st.recursive(SCALARS, lambda kids: st.one_of(
    st.lists(kids, max_size=3), st.dictionaries(KEYS, kids, max_size=4)), max_leaves=12)


def known_key_values():
    """Return flat dicts of real keys with random values of any type."""
    return st.dictionaries(st.sampled_from(Scenario.keys()), SCALARS, max_size=6)


def unflatten(flat):
    tree = {}
    for key, value in flat.items():
        node = tree
        *groups, leaf = key.split('.')
        for g in groups:
            node = node.setdefault(g, {})
        node[leaf] = value
    return tree


def check_params_outcome(path, expect_key=None):
    try:
        flat = load_params_yaml(path)
        scenario = Scenario.from_params(flat, source=str(path))
    except ParamError as exc:
        message = str(exc)
        assert message.startswith(str(path)), message
        if expect_key is not None and 'not valid YAML' not in message:
            assert any(k in message for k in expect_key), message
        return None
    assert isinstance(scenario, Scenario)
    return scenario


def dump(tree):
    # YAML 1.1 has no literal for ints beyond 64 bits in practice; PyYAML writes them fine.
    return yaml.safe_dump(tree, allow_unicode=True)


@FUZZ
@given(data=st.binary(max_size=300))
def test_params_loader_survives_random_bytes(tmp_path, data):
    path = tmp_path / 'bytes.yaml'
    path.write_bytes(data)
    check_params_outcome(path)


@FUZZ
@given(tree=TREES)
def test_params_loader_survives_random_yaml_trees(tmp_path, tree):
    path = tmp_path / 'tree.yaml'
    path.write_text(dump({'/**': {'ros__parameters': tree}}))
    check_params_outcome(path)
    path.write_text(dump(tree))
    check_params_outcome(path)


@FUZZ
@given(flat=known_key_values(),
       extra=st.dictionaries(st.text(min_size=1, max_size=5), SCALARS, max_size=2))
def test_scenario_refusals_name_the_key(tmp_path, flat, extra):
    path = tmp_path / 'keys.yaml'
    flat = dict(flat)
    unknown = {f'fuzz.{k}': v for k, v in extra.items()}
    path.write_text(dump({'/**': {'ros__parameters': unflatten({**flat, **unknown})}}))
    scenario = check_params_outcome(path, expect_key=list(flat) + list(unknown) + [
        'delta_pos_m'])
    if unknown:
        assert scenario is None
    if scenario is not None:
        for key, value in flat.items():
            got = scenario.to_params()[key]
            assert got == value or (isinstance(value, float) and math.isclose(got, value))


def test_recursive_alias_and_impossible_date_are_param_errors(tmp_path):
    for text in ('/**: &a\n  ros__parameters: *a\n',
                 '/**:\n  ros__parameters:\n    d: 2001-02-30\n',
                 '/**: &a {ros__parameters: {t: *a}}\n', '[' * 5000):
        path = tmp_path / 'odd.yaml'
        path.write_text(text)
        check_params_outcome(path)


# -- issue 14.3: the strict params loader takes every number a dumper writes ---------------
@FUZZ
@given(value=st.one_of(st.floats(allow_nan=False), st.integers(-10 ** 30, 10 ** 30),
                       st.booleans(), st.text(max_size=12)))
def test_strict_loader_reads_back_what_yaml_dumpers_write(value):
    from dualstage_common.params import parse_params_yaml
    for text in (yaml.safe_dump({'a': value}, allow_unicode=True),
                 yaml.safe_dump({'a': value}, allow_unicode=False)):
        try:
            got = parse_params_yaml(text, 'mem')['a']
        except ParamError as exc:
            # only a string of non-ASCII digits written plain is refused (it looks like a
            # number to a reader); the refusal says so
            assert isinstance(value, str) and 'non-ASCII digits' in str(exc), (value, exc)
            continue
        assert got == value and type(got) is type(value)


@FUZZ
@given(names=st.lists(st.sampled_from(['a', 'b', 'c']), min_size=2, max_size=6),
       alias_at=st.integers(0, 5))
def test_any_alias_or_repeated_key_is_refused(names, alias_at):
    from dualstage_common.params import parse_params_yaml
    has_alias = 1 <= alias_at < len(names)
    lines = [f'{names[0]}: &x0 0'] + [
        f'{n}: *x0' if i == alias_at else f'{n}: {i}' for i, n in enumerate(names) if i]
    text = '\n'.join(lines) + '\n'
    repeated = len(set(names)) < len(names)
    try:
        doc = parse_params_yaml(text, 'mem')
    except ParamError as exc:
        assert has_alias or repeated
        assert ('alias *x0 refused' in str(exc)) if has_alias else ('duplicate key' in str(exc))
        return
    assert not has_alias and not repeated and set(doc) == set(names)


@FUZZ
@given(x=st.floats(-0.25, 0.25), y=st.floats(-0.25, 0.25))
def test_pattern_takes_every_float_repr(tmp_path, x, y):
    path = tmp_path / 'repr.csv'
    path.write_text(f'x,y\n0,0\n{x!r},{y!r}\n')
    outcome = load_pattern(path)
    if (x, y) == (0.0, 0.0):
        assert isinstance(outcome, PatternError)  # a duplicate of the previous target
    else:
        assert isinstance(outcome, Pattern) and tuple(outcome.targets_m[1]) == (x, y)
