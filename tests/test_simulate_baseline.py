"""
`simulate` gives the stored metrics (issue 12: the package split changed nothing).

tests/data/metrics_{grid,irregular}_baseline.json were written by the code before the layout
change and compared equal after it (difference 0 on every float); they are regenerated only
on purpose, when a change is meant to change the run (issue 16: limits judged on the plants,
the exact fine loop), with DUALSTAGE_REGEN=1. The run uses the MPC's QPs solved exactly
(test_closed_loop.EXACT_QP: OSQP polished at 1e-10), where three OpenBLAS kernels agree to
1.6e-14 N m (test_closed_loop's derivation): FLOAT_RTOL 1e-9 leaves room for another x86-64's
BLAS or libm and is still far below any change of the run (the regression test's smallest
seen change is ~1.5e-5 relative). Every key is compared except the ones that measure the
computer, not the run: mpc_solve_ms_mean and mpc_solve_ms_p99 (wall-clock solve times) and
deadline_misses (offline: the coarse steps whose wall-clock compute time exceeded Ts).
Counts must be equal.
"""

import dataclasses
import json
import os
from pathlib import Path

import pytest
from test_closed_loop import EXACT_QP

from dualstage_sim.closed_loop import metrics_json, run
from dualstage_sim.metrics import METRIC_KEYS
from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / 'data'
WALL_CLOCK_KEYS = ('mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses')
FLOAT_RTOL = 1e-9


@pytest.mark.parametrize('pattern', ['grid', 'irregular'])
def test_simulate_reproduces_the_stored_metrics(pattern):
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    scenario = dataclasses.replace(scenario, mpc=dataclasses.replace(scenario.mpc, **EXACT_QP))
    result = run(scenario, scenario.load_pattern(ROOT / 'config' / 'patterns' /
                                                 f'{pattern}.csv'), progress=False)
    stored = DATA / f'metrics_{pattern}_baseline.json'
    if os.environ.get('DUALSTAGE_REGEN') == '1':
        stored.write_text(metrics_json(result.metrics) + '\n')
        pytest.skip(f'regenerated {stored}')
    baseline = json.loads(stored.read_text())
    assert tuple(baseline) == METRIC_KEYS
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
