"""Tests of the whole-pattern planning of the governor (pattern_plan, issue 13.3)."""

from dataclasses import replace
from pathlib import Path

from hypothesis import assume, event, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from budget import examples
from dualstage_common.params import load_params_yaml, ParamError
from dualstage_common.pattern import Pattern, PatternError
from dualstage_common.plant_config import PlantConfig
from dualstage_governor import pattern_plan
from dualstage_governor.config import GovernorConfig
from dualstage_governor.governor import Governor
from dualstage_governor.pattern_plan import candidate_configs, plan_pattern
from test_governor import grid

ROOT = Path(__file__).resolve().parent.parent
DEFAULTS = load_params_yaml(ROOT / 'config' / 'default.yaml')
PLANT = PlantConfig.from_params({})
CAPPED = GovernorConfig(cruise_cap_factor=1.0)                     # one plan: the cap
UNPLANNED = GovernorConfig(plan_cruise_cap_factor=0.0)             # one plan: no cap
# the case of bench/speed_search.py where the look-ahead search was slowest without the cap
# (serpentine #1301: 8 targets in the fine field, 0.31 s with the cap, 0.42 s without)
SERPENTINE_8 = grid(4, 2, 0.004888584148309236, 0.003235042097899099)


# --------------------------------------------------------------------------- candidates

def test_planning_is_off_for_one_plan():
    for cfg in (GovernorConfig(plan_cruise_cap_factor=0.0),
                GovernorConfig(cruise_cap_factor=1.0, plan_cruise_cap_factor=1.0),
                GovernorConfig(speed_search='paper')):
        (label, only), = candidate_configs(cfg)
        assert only is cfg


def test_the_candidates_are_the_own_plan_and_the_capped_one_each_without_planning():
    cfg = GovernorConfig(cruise_cap_factor=0.0, plan_cruise_cap_factor=0.9)
    (cap_label, cap), (own_label, own) = candidate_configs(cfg)    # the capped plan first
    assert own == replace(cfg, plan_cruise_cap_factor=0.0)
    assert cap == replace(cfg, cruise_cap_factor=0.9, plan_cruise_cap_factor=0.0)
    assert own_label == 'cruise cap off' and cap_label == 'cruise cap 0.9'
    assert all(len(candidate_configs(c)) == 1 for c in (own, cap))


def test_the_planning_factor_is_validated():
    with pytest.raises(ParamError):
        GovernorConfig(plan_cruise_cap_factor=-1.0)


# --------------------------------------------------------------------- plan_pattern logic

class FakeRun:
    """A run whose last arrival is committed at step arrive_step (done at done_s)."""

    TS = 0.025

    def __init__(self, arrive_step=None, done_s=None, stall_step=None):
        self.arrive_step, self.done_s, self.stall_step = arrive_step, done_s, stall_step
        self.k = 0

    def step(self):
        self.k += 1

    @property
    def stalled(self):
        return self.stall_step is not None and self.k >= self.stall_step

    @property
    def planned_done_s(self):
        return self.done_s if self.arrive_step is not None and self.k >= self.arrive_step \
            else None

    @property
    def committed_until_s(self):
        return (self.k + 41) * self.TS


def plan_of(*runs, progress=None):
    cands = tuple((f'c{i}', replace(UNPLANNED, n_fir=100 + i)) for i in range(len(runs)))
    by_cfg = {c.n_fir: r for (_, c), r in zip(cands, runs)}
    return plan_pattern(cands, lambda c: by_cfg[c.n_fir], progress or (lambda line: None))


def test_the_earliest_plan_is_chosen_and_the_slower_one_pruned():
    fast, slow = FakeRun(20, 1.6), FakeRun(30, 1.9)
    plan = plan_of(slow, fast)
    assert plan.chosen == 1 and plan.config.n_fir == 101
    assert [o.end for o in plan.outcomes] == ['pruned', 'arrived']
    assert plan.outcomes[1].done_s == 1.6
    # pruned once its committed ref reached 1.6 s: it could only arrive later
    assert slow.committed_until_s >= 1.6 and slow.k < slow.arrive_step


def test_a_tie_keeps_the_first_candidate():
    plan = plan_of(FakeRun(20, 1.6), FakeRun(20, 1.6))
    assert plan.chosen == 0
    assert [o.done_s for o in plan.outcomes] == [1.6, 1.6]


def test_a_stalled_plan_loses_and_all_stalled_keeps_the_first():
    plan = plan_of(FakeRun(stall_step=5), FakeRun(40, 2.0))
    assert plan.chosen == 1 and plan.outcomes[0].end == 'stalled'
    plan = plan_of(FakeRun(stall_step=5), FakeRun(stall_step=9))
    assert plan.chosen == 0 and [o.end for o in plan.outcomes] == ['stalled', 'stalled']


def test_progress_lines_after_the_threshold_and_a_summary(monkeypatch):
    monkeypatch.setattr(pattern_plan, 'PROGRESS_AFTER_S', 0.0)
    monkeypatch.setattr(pattern_plan, 'PROGRESS_EVERY_S', 0.0)
    lines = []
    plan = plan_of(FakeRun(3, 0.5), FakeRun(5, 0.7), progress=lines.append)
    assert lines[0].startswith('governor: planning the pattern: c0 at t = ')
    assert lines[-1] == 'governor: ' + plan.summary()
    assert 'c0: 0.500 s' in lines[-1] and 'running c0' in lines[-1]


def test_no_candidate_is_refused():
    with pytest.raises(ValueError):
        plan_pattern((), lambda c: None)


# ------------------------------------------------------------------------- the governor

def done_s(gov, max_steps=20000):
    """Step the governor until its last arrival is committed; return its planned time [s]."""
    while gov.planned_done_s is None and not gov.stalled and gov.k < max_steps:
        gov.step()
    return gov.planned_done_s


def test_the_capped_plan_is_run_where_it_is_faster_and_reproduced_step_by_step():
    gov = Governor(PLANT, GovernorConfig(), SERPENTINE_8, progress=lambda line: None)
    t_own = done_s(Governor(PLANT, UNPLANNED, SERPENTINE_8))
    t_cap = done_s(Governor(PLANT, CAPPED, SERPENTINE_8))
    assert t_cap < t_own                                  # the case: the cap is faster here
    assert gov.plan.chosen == 0 and gov.cfg.cruise_cap_factor == 1.0
    assert gov.requested_cfg == GovernorConfig()
    assert [o.done_s for o in gov.plan.outcomes] == [t_cap, t_own]
    # the run commits the chosen plan exactly: the same steps as the capped governor's
    ref = Governor(PLANT, CAPPED, SERPENTINE_8)
    while not gov.finished:
        a, b = gov.step(), ref.step()
        np.testing.assert_array_equal(a.ref_pos_m, b.ref_pos_m)
        np.testing.assert_array_equal(a.horizon.x.ys_bar_m, b.horizon.x.ys_bar_m)
        np.testing.assert_array_equal(a.horizon.y.terminal, b.horizon.y.terminal)
        assert a.status == b.status
    assert ref.finished and gov.planned_done_s == t_cap


def test_the_own_plan_is_run_where_it_is_faster():
    pattern = grid(3, 2)
    gov = Governor(PLANT, GovernorConfig(), pattern, progress=lambda line: None)
    t_own = done_s(Governor(PLANT, UNPLANNED, pattern))
    assert gov.plan.chosen == 1 and gov.cfg == UNPLANNED
    assert gov.plan.outcomes[1].done_s == t_own == done_s(gov)
    cap = gov.plan.outcomes[0]                    # slower: arrived later, or pruned
    assert cap.done_s > t_own if cap.end == 'arrived' else cap.end == 'pruned'


def test_one_plan_without_planning():
    gov = Governor(PLANT, CAPPED, grid(2, 1))
    assert gov.plan is None and gov.cfg is CAPPED


def test_a_cap_that_binds_nowhere_plans_once():
    # cap 10: 2.2 m/s per axis, above the hold cap (0.28 m/s): the same route limits, the
    # same run, so nothing is planned
    gov = Governor(PLANT, GovernorConfig(plan_cruise_cap_factor=10.0), grid(2, 1))
    assert gov.plan is None and gov.cfg == GovernorConfig(plan_cruise_cap_factor=10.0)


def test_a_refusal_comes_from_the_planned_governor_as_from_one_plan():
    far = Pattern.from_points([(0.0, 0.0), (5.0, 0.0)])
    for cfg in (GovernorConfig(), UNPLANNED):
        with pytest.raises(PatternError, match='outside the governor reach'):
            Governor(PLANT, cfg, far)


SCALED = ('coarse.{a}.u_max_nm', 'coarse.{a}.v_max_mps', 'fine.{a}.stroke_m',
          'fine.{a}.v_max_mps', 'fine.{a}.a_max_mps2')


@settings(derandomize=True, max_examples=examples(12, 4), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(points=st.lists(st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02)),
                       min_size=2, max_size=5, unique=True),
       scale=st.lists(st.floats(0.5, 2.0), min_size=len(SCALED), max_size=len(SCALED)),
       cap=st.sampled_from([0.8, 1.0, 1.2]))
def test_without_the_cap_never_slower_than_with_it(points, scale, cap):
    # the guarantee of pattern_plan: the default governor (no cruise cap, the capped plan as
    # a candidate) has its ref on the last target no later than the capped governor (one
    # plan), on small patterns and randomly scaled limits (the same factor on both axes)
    flat = dict(DEFAULTS)
    for key, f in zip(SCALED, scale):
        for a in ('x', 'y'):
            flat[key.format(a=a)] = float(DEFAULTS[key.format(a=a)]) * f
    try:
        plant = PlantConfig.from_params(flat)
        pattern = Pattern.from_points(points)
        no_cap = replace(GovernorConfig.from_params(flat), cruise_cap_factor=0.0,
                         plan_cruise_cap_factor=cap)
        planned = Governor(plant, no_cap, pattern, progress=lambda line: None)
    except (ParamError, PatternError):
        assume(False)
    capped = Governor(plant, replace(no_cap, cruise_cap_factor=cap), pattern)
    t_planned, t_capped = done_s(planned), done_s(capped)
    assume(t_capped is not None)           # a capped run that stalls has no time to beat
    assert t_planned is not None and t_planned <= t_capped
    plan = planned.plan
    event('one plan (the cap binds nowhere)' if plan is None else
          f'plan run: {plan.outcomes[plan.chosen].label}')
    t_greedy = done_s(Governor(plant, replace(no_cap, plan_cruise_cap_factor=0.0), pattern))
    assert t_greedy is None or t_planned <= t_greedy
