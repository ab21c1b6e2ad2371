"""Tests of the look-ahead speed search (speed_plan) and its tail (continued_stopping_plan)."""

from dataclasses import dataclass
import math
from pathlib import Path
import sys
import tempfile

from hypothesis import assume, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from budget import examples
from dualstage_common.horizon import GovernorStatus
from dualstage_common.pattern import Pattern
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.profile import (continued_stopping_plan, PieceKind, plan_reference,
                                        RefCursor, Route, stopping_plan)
from dualstage_governor.speed_plan import lookahead_search, SpeedSearchConfig
from test_governor import grid, reached_targets, recheck, run

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))
from sweep import run_case  # noqa: E402

from dualstage_common.params import load_params_yaml  # noqa: E402

SWEEP_BASE = load_params_yaml(ROOT / 'config' / 'default.yaml')
PLANT = PlantConfig.from_params({})
CFG = SpeedSearchConfig(min_scale=0.9 ** 60, growth=2.0, rel_tol=0.03, max_evals=60)


@dataclass
class FakeProbe:
    scale: float
    ok: bool
    ahead: bool


class Thresholds:
    """A candidate passes ahead for s <= ahead_max and the one-step test for s <= ok_max."""

    def __init__(self, ahead_max, ok_max):
        self.ahead_max, self.ok_max = ahead_max, ok_max
        self.calls = []

    def __call__(self, scale, one_step):
        self.calls.append((scale, one_step))
        ahead = scale <= self.ahead_max
        return FakeProbe(scale, ahead or (one_step and scale <= self.ok_max), ahead)


def max_evals_bound(cfg):
    return max(cfg.max_evals, 2) + 2


def test_top_scale_that_passes_ahead_is_taken_at_once():
    f = Thresholds(1.0, 1.0)
    choice = lookahead_search(f, 0.3, CFG)
    assert choice.chosen.scale == pytest.approx(0.6) and choice.chosen.ahead
    assert choice.evaluations == 1 and choice.first_failed is None


@pytest.mark.parametrize('last', [1.0, 0.5, 0.01, CFG.min_scale])
@pytest.mark.parametrize('ahead_max', [0.95, 0.41, 0.2, 0.013, 2 * CFG.min_scale])
def test_largest_scale_that_passes_ahead_is_found_to_the_tolerance(last, ahead_max):
    f = Thresholds(ahead_max, 1.0)
    top = min(1.0, last * CFG.growth)
    choice = lookahead_search(f, last, CFG)
    if ahead_max >= top:
        assert choice.chosen.scale == top
        return
    assert choice.chosen.ahead
    assert ahead_max / (1.0 + CFG.rel_tol) <= choice.chosen.scale <= ahead_max
    assert choice.first_failed is not None and not choice.first_failed.ahead
    assert choice.evaluations == len(f.calls) <= max_evals_bound(CFG)


def test_a_one_step_candidate_is_the_backup_only_when_nothing_passes_ahead():
    # nothing passes ahead: the top scale if it passes the one-step test, else the slowest
    f = Thresholds(-1.0, 1.0)
    choice = lookahead_search(f, 0.4, CFG)
    assert choice.chosen.ok and not choice.chosen.ahead
    assert choice.chosen.scale == pytest.approx(0.8)
    f = Thresholds(-1.0, CFG.min_scale)
    choice = lookahead_search(f, 0.4, CFG)
    assert choice.chosen.scale == CFG.min_scale and not choice.chosen.ahead
    choice = lookahead_search(Thresholds(-1.0, -1.0), 0.4, CFG)
    assert choice.chosen is None and choice.first_failed is not None


def test_a_scale_that_passes_ahead_wins_over_a_faster_one_step_one():
    f = Thresholds(0.3, 1.0)
    choice = lookahead_search(f, 0.5, CFG)
    assert choice.chosen.ahead and choice.chosen.scale <= 0.3
    assert all(not one_step for _, one_step in f.calls)   # no one-step test was needed


def test_config_is_validated():
    for bad in ({'min_scale': 0.0}, {'min_scale': 1.5}, {'growth': 0.9}, {'rel_tol': 0.0},
                {'max_evals': 0}):
        kw = {**CFG.__dict__, **bad}
        with pytest.raises(ValueError):
            SpeedSearchConfig(**kw)


@settings(derandomize=True, max_examples=examples(300, 40), deadline=None)
@given(flags=st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=80),
       last=st.floats(1e-4, 1.0), max_evals=st.integers(1, 70),
       rel_tol=st.floats(1e-3, 1.0), growth=st.floats(1.0, 5.0))
def test_any_answers_end_in_bounded_evaluations_and_a_passed_candidate(
        flags, last, max_evals, rel_tol, growth):
    # whatever the checks answer (not monotone in the scale at all), the search ends within
    # its bound and commits only a candidate that passed: ahead if any probe passed ahead
    cfg = SpeedSearchConfig(CFG.min_scale, growth, rel_tol, max_evals)
    seen = []

    def evaluate(scale, one_step):
        ahead, ok = flags[len(seen) % len(flags)]
        p = FakeProbe(scale, ahead or (one_step and ok), ahead)
        seen.append(p)
        assert cfg.min_scale <= scale <= 1.0
        return p

    choice = lookahead_search(evaluate, last, cfg)
    assert choice.evaluations == len(seen) <= max_evals_bound(cfg)
    if choice.chosen is not None:
        assert choice.chosen.ok and choice.chosen in seen
    if any(p.ahead for p in seen):
        assert choice.chosen.ahead
        assert choice.chosen.scale == max(p.scale for p in seen if p.ahead)
    elif any(p.ok for p in seen):
        assert choice.chosen is not None


# ------------------------------------------------------------------- the look-ahead tail

ROUTE = Route.build(np.array([[0.0, 0.0], [0.03, 0.0], [0.03, 0.01], [0.0, 0.01]]),
                    np.array([0.0, 0.0, 0.02, 0.0]), [0.2, 0.2], [30.0, 30.0])


def _plan(cursor, duration_s=1.0, scale=1.0):
    return plan_reference(cursor, ROUTE, scale, duration_s, True, 0.0, 1.0)


def test_zero_horizon_is_the_stopping_plan():
    plan, _, arrivals = _plan(RefCursor(1, 0.0, 0.0, False))
    for t_from in (0.01, 0.05, 0.1):
        for brake in (0.0, 0.1):
            tail = continued_stopping_plan(plan, arrivals, ROUTE, t_from, 0.0, brake)
            ref = stopping_plan(plan.cursor_at(t_from), ROUTE, brake)
            np.testing.assert_array_equal(tail.table, ref.table)


def test_tail_keeps_the_plan_then_stops_and_holds():
    plan, _, arrivals = _plan(RefCursor(1, 0.0, 0.0, False))
    t_from, horizon = 0.025, 0.05          # the move 0 -> 1 takes 0.157 s: no arrival inside
    assert all(t > t_from + horizon for t, _ in arrivals)
    tail = continued_stopping_plan(plan, arrivals, ROUTE, t_from, horizon, 0.1)
    t = np.arange(1, 51) * 1e-3
    # the same pieces, shifted in time: equal up to the rounding of t + t_from (1 ulp)
    np.testing.assert_allclose(tail.sample_block(t), plan.sample_block(t + t_from),
                               rtol=0.0, atol=1e-17)
    # then it brakes (continuous in position and velocity) and holds
    assert int(tail.table[-1, 1]) == PieceKind.REST
    t_all = np.arange(1, 400) * 1e-3
    block = tail.sample_block(t_all)
    assert np.all(np.abs(np.diff(block[:, 0])) <= 0.2 * 1e-3 * (1 + 1e-9))
    np.testing.assert_array_equal(block[-1, 2:4], 0.0)
    c = tail.cursor_at(0.4)
    assert c.target == 1 and not c.arrived and c.v_mps == 0.0 and c.s_m < ROUTE.distance_m[1]


def test_tail_rests_on_the_target_at_the_first_arrival_and_never_reaches_it():
    plan, _, arrivals = _plan(RefCursor(1, 0.02, 0.2, False))
    t_arr, j = arrivals[0]
    tail = continued_stopping_plan(plan, arrivals, ROUTE, 0.01, 1.0, 0.1)
    assert tail.hold_start_s() == pytest.approx(t_arr - 0.01)
    c = tail.cursor_at(tail.hold_start_s() + 0.1)
    assert (c.target, c.arrived, c.v_mps) == (j, False, 0.0)
    assert c.s_m == ROUTE.distance_m[j]          # the next plan from here reports the arrival
    np.testing.assert_allclose(tail.hold_position(), ROUTE.targets_m[j], atol=1e-15)
    _, _, again = plan_reference(c, ROUTE, 1.0, 0.01)
    assert again[0] == (0.0, j)


def test_tail_from_a_dwell_departs_and_stops_on_the_next_move():
    plan, _, arrivals = _plan(RefCursor(2, 0.0, 0.0, True, 0.02))
    tail = continued_stopping_plan(plan, arrivals, ROUTE, 0.01, 0.05, 0.0)
    c0 = tail.cursor_at(0.005)
    assert c0.arrived and c0.target == 2 and c0.dwell_left_s == pytest.approx(0.005)
    end = tail.cursor_at(5.0)
    assert end.target == 3 and not end.arrived and end.v_mps == 0.0


def test_negative_horizon_is_refused():
    plan, _, arrivals = _plan(RefCursor(1, 0.0, 0.0, False))
    with pytest.raises(ValueError):
        continued_stopping_plan(plan, arrivals, ROUTE, 0.0, -0.1)


# ------------------------------------------------------------------- in the governor

@pytest.mark.parametrize('cap', [1.0, 0.0], ids=['cap', 'no-cap'])
def test_lookahead_governor_finishes_feasibly_on_a_grid(cap):
    pattern = grid(3, 2)
    cfg = GovernorConfig(speed_search='lookahead', cruise_cap_factor=cap)
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished and not gov.stalled
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == list(range(len(pattern)))
    # without the cruise cap the hold cap still bounds ref's speed (the fine stage's a_max)
    vel = np.concatenate([s.ref_vel_mps for s in steps])
    assert np.all(np.abs(vel) <= gov.hold_cap_mps() * (1 + 1e-9))


def test_lookahead_keeps_the_cruise_where_bisect_brakes():
    # bisect commits a step its plan cannot keep, then brakes on the soft tail (FALLBACK);
    # the look-ahead search commits speeds its plan can keep: fewer fallback steps and ref on
    # the last target sooner (the first 10 targets of random.csv, long diagonal jumps, with
    # the chord-form rows and per-step boxes of issue 13: 1 -> 0 fallbacks, 6.53 -> 5.76 s;
    # on a small grid nothing binds any more and the two searches tie); both with the
    # cruise cap of bisect (factor 1: without it bisect's deep slowdowns are the issue)
    from dualstage_common.pattern import load_pattern_csv
    shipped = load_pattern_csv(Path(__file__).resolve().parent.parent / 'config' / 'patterns'
                               / 'random.csv')
    pattern = Pattern.from_points(shipped.targets_m[:10])
    fallbacks, done_s = {}, {}
    for search in ('bisect', 'lookahead'):
        cfg = GovernorConfig(speed_search=search, cruise_cap_factor=1.0)
        gov, steps = run(PLANT, cfg, pattern)
        assert gov.finished
        fallbacks[search] = sum(s.status == GovernorStatus.FALLBACK for s in steps)
        done_s[search] = gov._done_time_s
    assert fallbacks['lookahead'] < fallbacks['bisect']
    assert done_s['lookahead'] < done_s['bisect']


@pytest.mark.slow
@settings(derandomize=True, max_examples=examples(8, 3), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(seed=st.integers(0, 10 ** 6), cap=st.sampled_from([1.0, 0.0]),
       steps_ahead=st.sampled_from([0, 1, 4, 12]))
def test_random_patterns_on_scaled_machines_finish_within_every_limit(seed, cap, steps_ahead):
    # the closed loop (plants, MPC, fine PID) with the look-ahead search on a drawn machine
    # (every limit, inertia and damping scaled, bench/sweep.py): finished, no stall, every
    # target reached, every plant-measured limit ratio <= 1, no infeasible MPC step
    base = {**SWEEP_BASE, 'governor.speed_search': 'lookahead', 'governor.cruise_cap_factor': cap,
            'governor.lookahead_steps': steps_ahead}
    family = ('serpentine', 'random', 'clustered', 'revisits')[seed % 4]
    with tempfile.TemporaryDirectory() as tmp:
        rec = run_case(family, seed, base, Path(tmp), points=(5, 10))
    assume(rec['outcome'] != 'refused')    # a machine the scenario refuses (exit 2, named)
    assert rec['outcome'] == 'ok', rec
    assert rec['metrics']['points_reached'] == rec['metrics']['points_total']
    assert rec['worst_ratio'] <= 1.0


def test_the_slowest_scale_bound_is_sigma_to_the_iterations():
    cfg = GovernorConfig(speed_search='lookahead', max_slowdown_iters=10)
    assert cfg.min_speed_scale == pytest.approx(0.9 ** 10)
    assert math.isclose(CFG.min_scale, GovernorConfig().min_speed_scale)
