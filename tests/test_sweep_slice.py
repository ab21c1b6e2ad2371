"""A fast hypothesis slice of bench/sweep.py: the issue 16 guarantees on drawn machines."""

from pathlib import Path
import sys
import tempfile

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
from sweep import _nested, CLEAR_REFUSAL, FAMILIES, OUTCOMES, run_case  # noqa: E402
from sweep import SCALE_HI, SCALE_LO, scaled_params, SCALED_KEYS  # noqa: E402

from dualstage_common.params import load_params_yaml  # noqa: E402

BASE = load_params_yaml(Path(__file__).resolve().parent.parent / 'config' / 'default.yaml')


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(family=st.sampled_from(sorted(FAMILIES)), seed=st.integers(0, 10 ** 6))
def test_an_accepted_case_holds_every_limit_and_hits_every_target(family, seed):
    # every plant-measured ratio <= 1, every target reached, no infeasible MPC step, no
    # stall; or a clean refusal (exit 2 naming the key and axis, or the file and row)
    with tempfile.TemporaryDirectory() as tmp:
        rec = run_case(family, seed, BASE, Path(tmp), points=(5, 12))
    assert rec['outcome'] in OUTCOMES
    assert rec['outcome'] in ('ok', 'refused'), rec


def test_drawn_machines_scale_every_key_within_its_range():
    for seed in range(50):
        flat = scaled_params(np.random.default_rng(seed), BASE)
        for key in SCALED_KEYS:
            assert SCALE_LO <= flat[key] / BASE[key] <= SCALE_HI, key
        assert flat['governor.delta_pos_m'] > 0.0
        v_min = min(flat[f'coarse.{a}.v_max_mps'] for a in 'xy')
        assert 0.0 < flat['governor.delta_vel_mps'] < v_min


@pytest.mark.parametrize('key, value, named', [
    ('fine.x.v_max_mps', 0.5, 'fine.x.v_max_mps'),
    ('governor.delta_vel_mps', 0.9, 'coarse.x.u_max_nm')])
def test_a_refusal_exits_2_and_names_the_key_and_axis(tmp_path, capsys, key, value, named):
    # the second is a coupled check of the governor's (the terminal box at rest, Prop. 1):
    # it used to escape simulate as a traceback
    from dualstage_sim.simulate_cli import simulate_main
    flat = dict(BASE)
    flat[key] = value
    params = tmp_path / 'p.yaml'
    params.write_text(yaml.safe_dump(_nested(flat)))
    pattern = tmp_path / 'p.csv'
    pattern.write_text('x,y\n0,0\n0.01,0\n')
    status = simulate_main(['--params', str(params), '--pattern', str(pattern), '--out',
                            str(tmp_path / 'out'), '--no-progress'])
    err = capsys.readouterr().err
    assert status == 2
    assert named in err and CLEAR_REFUSAL.search(err)
    assert not (tmp_path / 'out').exists()        # nothing half-written
