"""Tests for dualstage_common.pattern: CSV targets and every refusal with file and row."""

from pathlib import Path

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.pattern import load_pattern_csv, Pattern, PatternError

ROOT = Path(__file__).resolve().parent.parent
REACH = (0.26, 0.26)


def write(tmp_path, text, name='p.csv'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_loads_targets_and_dwell_in_order(tmp_path):
    path = write(tmp_path, ' X , y ,dwell_s\n0,0,0\n0.01,-0.02,0.5\n\n0.03,0.04,0\n')
    p = load_pattern_csv(path, reach_m=REACH)
    np.testing.assert_array_equal(p.targets_m, [[0, 0], [0.01, -0.02], [0.03, 0.04]])
    np.testing.assert_array_equal(p.dwell_s, [0, 0.5, 0])
    assert len(p) == 3 and p.source == str(path)
    assert not p.targets_m.flags.writeable


def test_dwell_defaults_to_zero(tmp_path):
    p = load_pattern_csv(write(tmp_path, 'y,x\n1,2\n3,4\n'))
    np.testing.assert_array_equal(p.targets_m, [[2, 1], [4, 3]])
    np.testing.assert_array_equal(p.dwell_s, [0, 0])


@pytest.mark.parametrize('text, row, reason', [
    ('x\n0\n1\n', 1, 'missing column "y"'),
    ('y,dwell_s\n0,0\n1,0\n', 1, 'missing column "x"'),
    ('x,y,z\n0,0,0\n1,1,1\n', 1, 'unknown column'),
    ('x,y\n0,0\nnan,1\n', 3, 'not finite'),
    ('x,y\n0,0\n0.1,inf\n', 3, 'not finite'),
    ('x,y\n0,0\n0.1,abc\n', 3, 'not a number'),
    ('x,y\n0,0\n0.1\n', 3, '1 fields, header has 2'),
    ('x,y,dwell_s\n0,0,0\n0.1,0,-1\n', 3, 'negative'),
    ('x,y\n0,0\n0.1,0\n0.1,0\n', 4, 'duplicate'),
    ('x,y\n0,0\n0.3,0\n', 3, 'outside the reachable range'),
    ('x,y\n0,0\n0,-0.27\n', 3, 'outside the reachable range'),
])
def test_refusals_name_file_row_and_reason(tmp_path, text, row, reason):
    path = write(tmp_path, text)
    with pytest.raises(PatternError) as info:
        load_pattern_csv(path, reach_m=REACH)
    message = str(info.value)
    assert str(path) in message
    assert f'row {row}:' in message
    assert reason in message


def test_millimetre_values_get_a_hint(tmp_path):
    with pytest.raises(PatternError, match='millimetres'):
        load_pattern_csv(write(tmp_path, 'x,y\n0,0\n30,10\n'), reach_m=REACH)


@pytest.mark.parametrize('text, reason', [
    ('', 'empty'), ('\n  \n', 'empty'), ('x,y\n', 'at least two targets'),
    ('x,y\n0.1,0.1\n', 'at least two targets')])
def test_empty_and_too_short_files(tmp_path, text, reason):
    path = write(tmp_path, text)
    with pytest.raises(PatternError, match=reason) as info:
        load_pattern_csv(path)
    assert str(path) in str(info.value)


def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(PatternError, match='cannot read') as info:
        load_pattern_csv(tmp_path / 'nope.csv')
    assert 'nope.csv' in str(info.value)


def test_pattern_object_validates():
    with pytest.raises(PatternError):
        Pattern.from_points([[0, 0]])
    with pytest.raises(PatternError):
        Pattern.from_points([[0, 0], [1, np.nan]])
    with pytest.raises(PatternError):
        Pattern.from_points([[0, 0], [1, 1]], dwell_s=[0, -1])
    assert len(Pattern.from_points([[0, 0], [1, 1]])) == 2


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.floats(-0.26, 0.26), st.floats(-0.26, 0.26),
                          st.floats(0.0, 2.0)), min_size=2, max_size=20))
def test_round_trip_of_written_patterns(tmp_path_factory, rows):
    for a, b in zip(rows, rows[1:]):
        if (a[0], a[1]) == (b[0], b[1]):
            return
    path = tmp_path_factory.mktemp('pat') / 'p.csv'
    path.write_text('x,y,dwell_s\n' + ''.join(f'{x!r},{y!r},{d!r}\n' for x, y, d in rows))
    p = load_pattern_csv(path, reach_m=REACH)
    np.testing.assert_array_equal(p.targets_m, [[x, y] for x, y, _ in rows])
    np.testing.assert_array_equal(p.dwell_s, [d for _, _, d in rows])


@pytest.mark.parametrize('name', ['grid.csv', 'irregular.csv'])
def test_shipped_patterns_load_within_the_default_reach(name):
    p = load_pattern_csv(ROOT / 'config' / 'patterns' / name, reach_m=REACH)
    assert len(p) >= 10


def test_each_target_keeps_its_file_row_through_blank_lines_and_a_reorder(tmp_path):
    """Pattern.file_rows: the row (1 = header) of each file target, blank rows counted."""
    path = write(tmp_path, 'x,y\n0,0\n\n0.01,0\n0.02,0\n\n\n0.03,0\n')
    p = load_pattern_csv(path, reach_m=REACH)
    assert p.file_rows == (2, 4, 5, 8)
    assert p.row_name(2) == 'target 2 (row 5)'
    q = p.reordered([0, 3, 1, 2])
    assert q.file_rows == p.file_rows            # indexed by file target, not by visit
    assert [q.row_name(int(i)) for i in q.file_index] == [
        'target 0 (row 2)', 'target 3 (row 8)', 'target 1 (row 4)', 'target 2 (row 5)']
    assert Pattern(p.targets_m, p.dwell_s).row_name(1) == 'target 1'   # not from a file
    with pytest.raises(PatternError, match='file_rows must be 4 row numbers'):
        Pattern(p.targets_m, p.dwell_s, file_rows=(2, 3))
