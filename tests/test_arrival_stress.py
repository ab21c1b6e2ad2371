"""A slice of bench/arrival_stress.py: large-cell patterns whose arrivals the fine loop plans."""

from pathlib import Path
import sys
import tempfile

from hypothesis import given, HealthCheck, settings, strategies as st
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
from arrival_stress import FAMILIES, MACHINES, run_case, table  # noqa: E402

from dualstage_common.params import load_params_yaml  # noqa: E402

BASE = load_params_yaml(Path(__file__).resolve().parent.parent / 'config' / 'default.yaml')


@pytest.mark.slow
@settings(max_examples=4, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(machine=st.sampled_from(MACHINES), seed=st.integers(0, 10 ** 6))
def test_a_large_cell_serpentine_is_refused_at_load_or_lands_every_arrival(machine, seed):
    # the preflight's verdict on the plants: every limit held, every target reached at its
    # arrival tick within sim.target_tol_m; or a refusal by the governor's own checks
    with tempfile.TemporaryDirectory() as tmp:
        rec = run_case(machine, 'rows', seed, BASE, Path(tmp))
    assert rec['outcome'] in ('accepted', 'refused by the governor'), rec
    if rec['outcome'] == 'accepted':
        assert rec['unplannable'] == 0 and rec['worst_arrival_error_m'] <= 1e-5, rec


def test_the_table_counts_each_outcome_and_the_plans():
    recs = [{'machine': 'default', 'family': 'rows', 'seed': 1, 'outcome': 'accepted',
             'planned': 5, 'unplannable': 0, 'lp_solved': 1, 'worst_arrival_error_m': 2e-17},
            {'machine': 'scaled', 'family': 'rows', 'seed': 2,
             'outcome': 'refused by the governor'},
            {'machine': 'scaled', 'family': 'wide_random', 'seed': 3,
             'outcome': 'refused by the preflight', 'planned': 2, 'unplannable': 1,
             'lp_solved': 0, 'worst_arrival_error_m': 3e-5}]
    text = table(recs)
    assert '| default | rows | 1 | 0 | 1 | 0 | 5 | 0 | 1 | 2e-17 |' in text
    assert '| scaled | rows | 1 | 1 | 0 | 0 | 0 | 0 | 0 | 0 |' in text
    assert '| all | all | 3 | 1 | 1 | 1 | 7 | 1 | 1 | 3e-05 |' in text
    assert set(FAMILIES) == {'rows', 'wide_random'}
