"""
`simulate` gives the metrics it gave before the package split (issue 12: nothing may change).

tests/data/metrics_{grid,irregular}_baseline.json are the metrics of the code before the
layout change (default params, config/patterns/<name>.csv, the same machine). Every key is
compared except the ones that measure the computer, not the run: mpc_solve_ms_mean and
mpc_solve_ms_p99 (wall-clock solve times) and deadline_misses (offline: the coarse steps whose
wall-clock compute time exceeded Ts). Counts must be equal. Floats to FLOAT_RTOL relative:
reruns here are bit-identical (every float metric of grid, irregular and random compared
equal, difference 0, before and after the split), so the tolerance only leaves room for
another BLAS or libm in the last bits of a double; it is 1e6 times below the smallest change
the regression test in test_closed_loop.py must see (0.13 um on a 8.4 mm stroke, ~1.5e-5).
"""

import json
from pathlib import Path

import pytest

from dualstage_sim.closed_loop import run
from dualstage_sim.metrics import METRIC_KEYS
from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / 'data'
WALL_CLOCK_KEYS = ('mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses')
FLOAT_RTOL = 1e-12


@pytest.mark.parametrize('pattern', ['grid', 'irregular'])
def test_simulate_reproduces_the_metrics_before_the_split(pattern):
    baseline = json.loads((DATA / f'metrics_{pattern}_baseline.json').read_text())
    assert tuple(baseline) == METRIC_KEYS
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    result = run(scenario, scenario.load_pattern(ROOT / 'config' / 'patterns' /
                                                 f'{pattern}.csv'), progress=False)
    compared = 0
    for key, before in baseline.items():
        if key in WALL_CLOCK_KEYS:
            continue
        now = result.metrics[key]
        if isinstance(before, float):
            assert now == pytest.approx(before, rel=FLOAT_RTOL, abs=0.0), key
        else:
            assert type(now) is type(before) and now == before, key
        compared += 1
    assert compared == len(METRIC_KEYS) - len(WALL_CLOCK_KEYS)
