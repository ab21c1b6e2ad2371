"""
The chord-form stroke rows (issue 13.1) on drawn machines and patterns, judged on the plants.

Each example draws a machine (every coarse and fine limit, the inertia and the damping scaled
as in bench/sweep.py, delta_pos and delta_vel drawn) and a pattern of one of the sweep's
families, runs the offline closed loop and checks, on the plants' own trajectory:
- the proof's first step: |y_s(j) - ref(j)| <= d - max(w(j), w(j+1)) at every coarse sample;
- |ref - y_s| <= d_max,f at every fine tick and between ticks (ref straight between its
  samples, y_s with the plant's own acceleration inside the tick, exact at both ends under the
  held torque: the error leaves the larger end by at most max |y_s''| Tf^2 / 8);
- every plant-measured limit ratio <= 1, no infeasible MPC step, every target reached.
A drawn machine or pattern the project refuses (ParamError, PatternError) is not a case.
"""

from pathlib import Path
import sys
import warnings

from hypothesis import assume, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
from sweep import FAMILIES, MAX_HALF_EXTENT_M, scaled_params  # noqa: E402

from budget import examples  # noqa: E402
from dualstage_common.params import load_params_yaml, ParamError  # noqa: E402
from dualstage_common.pattern import Pattern, PatternError  # noqa: E402
from dualstage_governor.feasibility import chord_deviation_m  # noqa: E402
from dualstage_sim.closed_loop import default_governor, run  # noqa: E402
from dualstage_sim.metrics import RATIO_KEYS  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BASE = load_params_yaml(ROOT / 'config' / 'default.yaml')
ROUNDING_M = 1e-12


def stroke_errors(result, scenario):
    """Return (sample excess, tick ratio, between-tick ratio) of a run (per axis maxima)."""
    traj = result.trajectory
    nf = scenario.plant.timing.nf
    tf = scenario.plant.timing.tf_s
    ref, ys = traj.ref_pos_m, traj.coarse_pos_m
    # y_s'' inside tick i under its held torque moves monotonically from its value at the
    # tick's start to (L u(i) - b v(i+1)) / J at its end (eq. 3)
    gain = np.array([c.gain_n_per_nm for c in scenario.plant.coarse])
    damp = np.array([c.damping_nspm for c in scenario.plant.coarse])
    mass = np.array([c.inertia_kg for c in scenario.plant.coarse])
    acc_start = np.abs(traj.coarse_acc_mps2[:-1])
    acc_end = np.abs((gain * traj.torque_nm[:-1] - damp * traj.coarse_vel_mps[1:]) / mass)
    n_steps = (ref.shape[0] - 1) // nf
    d_f = np.array([f.stroke_m for f in scenario.plant.fine])
    # chord deviation of every period from the ticks, ref at the samples
    samples = ref[:n_steps * nf].reshape(n_steps, nf, 2).transpose(2, 0, 1)
    ends = ref[nf:n_steps * nf + 1:nf].T
    w = chord_deviation_m(samples, ends).T                  # (n_steps, 2): period 1..n_steps
    err = np.abs(ref - ys)
    at = err[nf:n_steps * nf:nf]                            # instants 1..n_steps-1
    room = np.maximum(w[:-1], w[1:])
    d = np.array([scenario.plant.stroke_bound_m(a) for a in ('x', 'y')])
    sample_excess = float(np.max(at - (d - room)))
    tick_ratio = float(np.max(err / d_f))
    # between ticks: ref linear, y_s'' = the held torque's (monotone in the tick)
    peak = np.maximum(acc_start, acc_end)
    between = np.maximum(err[:-1], err[1:]) + peak * tf ** 2 / 8
    between_ratio = float(np.max(between / d_f))
    return sample_excess, tick_ratio, between_ratio


def draw_case(seed, family, n):
    """Return (scenario, pattern) of a drawn case, or None if the project refuses it."""
    rng = np.random.default_rng(seed)
    flat = scaled_params(rng, BASE)
    flat['sim.max_run_time_s'] = 120.0
    try:
        scenario = Scenario.from_params(flat)
        half = min(0.8 * min(scenario.reach_m), MAX_HALF_EXTENT_M, 0.04)
        d_f = min(f.stroke_m for f in scenario.plant.fine)
        pts, dwell = FAMILIES[family](rng, n, half, d_f)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            pattern = Pattern.from_points([tuple(p) for p in pts], dwell_s=list(dwell))
            default_governor(scenario, pattern)            # a refusal raises here
    except (ParamError, PatternError):
        return None
    return scenario, pattern


@pytest.mark.slow
@settings(max_examples=examples(8, 3), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(family=st.sampled_from(sorted(FAMILIES)), seed=st.integers(0, 10 ** 6),
       n=st.integers(4, 10))
def test_drawn_cases_keep_ref_minus_ys_within_the_fine_stroke(family, seed, n):
    case = draw_case(seed, family, n)
    assume(case is not None)
    scenario, pattern = case
    result = run(scenario, pattern, progress=False)
    m = result.metrics
    assert result.finished and not result.stalled
    assert m['mpc_infeasible_steps'] == 0
    assert m['points_reached'] == m['points_total']
    for key in RATIO_KEYS:
        assert m[key] <= 1.0, (key, m[key])
    sample_excess, tick_ratio, between_ratio = stroke_errors(result, scenario)
    assert sample_excess <= ROUNDING_M            # the MPC's chord rows, on the plant
    assert tick_ratio <= 1.0 and between_ratio <= 1.0


def test_the_check_sees_a_stroke_excess():
    # the same measurement on a run whose fine stroke is too small for what it was planned
    # with must report the excess: the test above can fail
    case = None
    seed = 0
    while case is None:
        case = draw_case(seed, 'serpentine', 6)
        seed += 1
    scenario, pattern = case
    result = run(scenario, pattern, progress=False)
    excess, tick, between = stroke_errors(result, scenario)
    assert excess <= ROUNDING_M and tick <= 1.0 and between <= 1.0
    traj = result.trajectory
    shifted = traj.ref_pos_m.copy()
    nf = scenario.plant.timing.nf
    shifted[nf::nf] += 2.0 * min(f.stroke_m for f in scenario.plant.fine)
    bad = type('R', (), {'trajectory': type('T', (), {
        'ref_pos_m': shifted, 'coarse_pos_m': traj.coarse_pos_m,
        'coarse_acc_mps2': traj.coarse_acc_mps2, 'torque_nm': traj.torque_nm,
        'coarse_vel_mps': traj.coarse_vel_mps})()})()
    excess, tick, between = stroke_errors(bad, scenario)
    assert excess > 0.0 and tick > 1.0 and between > 1.0
