"""The throughput patterns of issue 8 (tools/make_patterns.py) and their files."""

import importlib.util
from pathlib import Path
import warnings

import numpy as np
import pytest

from dualstage_common.pattern import PatternWarning
from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
PATTERNS = ROOT / 'config' / 'patterns'
NAMES = ('random.csv', 'dense_grid.csv', 'sparse_jumps.csv')


def _load_tool():
    spec = importlib.util.spec_from_file_location('make_patterns',
                                                  ROOT / 'tools' / 'make_patterns.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope='module')
def tool():
    return _load_tool()


@pytest.fixture(scope='module')
def scenario():
    return Scenario.from_yaml(ROOT / 'config' / 'default.yaml')


def load(scenario, name):
    with warnings.catch_warnings():
        warnings.simplefilter('error', PatternWarning)      # no revisits, no unit doubts
        return scenario.load_pattern(PATTERNS / name)


@pytest.mark.parametrize('name', NAMES)
def test_pattern_files_are_plain_xy_and_within_reach(scenario, name):
    text = (PATTERNS / name).read_text()
    assert text.splitlines()[0] == 'x,y'
    assert '#' not in text
    pattern = load(scenario, name)
    reach = np.array(scenario.reach_m)
    assert np.all(np.abs(pattern.targets_m) <= reach)
    assert not pattern.dwell_s.any()


def test_files_are_what_the_generator_writes(tool, tmp_path):
    assert tool.main(['--check']) == 0
    # The check can fail: a copy with one changed digit is reported.
    for name in NAMES:
        (tmp_path / name).write_text((PATTERNS / name).read_text())
    bad = tmp_path / 'random.csv'
    bad.write_text(bad.read_text().replace('0.', '1.', 1))
    assert tool.main(['--check', '--out', str(tmp_path)]) == 1


def test_random_points_come_from_the_documented_seed(tool, scenario):
    pattern = load(scenario, 'random.csv')
    assert len(pattern) == tool.RANDOM_COUNT
    rng = np.random.default_rng(tool.RANDOM_SEED)
    expected = np.round(rng.uniform(-tool.RANDOM_HALF_RANGE_M, tool.RANDOM_HALF_RANGE_M,
                                    size=(tool.RANDOM_COUNT, 2)), 4)
    np.testing.assert_array_equal(pattern.targets_m, expected)
    assert np.all(np.abs(pattern.targets_m) <= tool.RANDOM_HALF_RANGE_M)


def _steps(targets):
    d = np.abs(np.diff(targets, axis=0))
    return [float(np.min(d[:, a][d[:, a] > 1e-12])) for a in range(2)]


def test_dense_grid_is_finer_than_the_default_grid(scenario):
    dense = load(scenario, 'dense_grid.csv')
    grid = scenario.load_pattern(PATTERNS / 'grid.csv')
    assert len(dense) > len(grid)
    for fine, coarse in zip(_steps(dense.targets_m), _steps(grid.targets_m)):
        assert fine < coarse
    # Serpentine: every move is one cell along one axis.
    moves = np.abs(np.diff(dense.targets_m, axis=0))
    assert np.all(np.count_nonzero(moves > 1e-12, axis=1) == 1)


def test_sparse_jumps_are_few_and_long(scenario):
    pattern = load(scenario, 'sparse_jumps.csv')
    jumps = np.max(np.abs(np.diff(pattern.targets_m, axis=0)), axis=1)   # eq. 9 distance
    assert len(pattern) <= 10
    assert jumps.min() >= 0.14
    # Far beyond the fine field: each jump is a coarse move of many fine strokes.
    assert jumps.min() > 10 * max(f.stroke_m for f in scenario.plant.fine)
