"""The goals of bench/speed_search.py (issue 13.3) are computed from the runs, never typed in."""

from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import speed_search  # noqa: E402

CAP, GREEDY, PLANNED = speed_search.CAP, speed_search.GREEDY, speed_search.PLANNED
NEVER_SLOWER = 'lookahead: removing the cruise cap never makes a case slower'


def fake_run(pattern, machine, time_s, ok=True, kind=None):
    run = {'pattern': pattern, 'machine': machine, 'ok': ok, 'end': 'finished',
           'problems': [] if ok else ['targets reached'], 'wall_s': 1.0,
           'metrics': {'inspection_time_s': time_s, 'points_total': 10}}
    if kind is not None:
        run.update(kind=kind, points=10)
    return run


def section(cap_s, greedy_s, planned_s, scaled_cases=40, ok=True):
    """One pattern (every machine at 1 s but the three compared) and scaled sweep cases."""
    times = {m: 1.0 for m in speed_search.MACHINES}
    times.update({CAP: 1.0, GREEDY: 1.0, PLANNED: 1.0})
    runs = {('grid', m): fake_run('grid', m, t) for m, t in times.items()}
    swept = {}
    for i in range(scaled_cases):
        name = f'random #{i}'
        first = i == 0
        for m, t in ((CAP, cap_s if first else 1.0), (GREEDY, greedy_s if first else 1.0),
                     (PLANNED, planned_s if first else 1.0)):
            swept[(name, m)] = fake_run(name, m, t, ok or not first, 'scaled')
    return speed_search.make_section(runs, ('grid',), 1.0, 1, swept)


def goal_of(sec, start):
    return next(g for g in sec['goals'] if g['goal'].startswith(start))


def test_planned_no_slower_meets_the_goal_even_where_the_greedy_search_is_slower():
    sec = section(cap_s=1.0, greedy_s=1.3, planned_s=1.0)
    g = goal_of(sec, NEVER_SLOWER)
    assert g['met'] and 'slower in 0/41 cases' in g['measured']
    assert 'one plan: 1, worst +30.0 %' in g['measured']
    assert goal_of(sec, 'at least 40 comparable')['met']


def test_a_slower_planned_case_fails_the_goal():
    g = goal_of(section(cap_s=1.0, greedy_s=1.0, planned_s=1.01), NEVER_SLOWER)
    assert not g['met'] and 'random #0 +1.0 %' in g['why']


def test_too_few_scaled_cases_fail_their_goal_and_a_case_out_of_a_limit_is_not_compared():
    assert not goal_of(section(1.0, 1.0, 1.0, scaled_cases=39), 'at least 40')['met']
    sec = section(cap_s=1.0, greedy_s=1.0, planned_s=2.0, ok=False)
    assert goal_of(sec, NEVER_SLOWER)['met']                  # not comparable: not counted
    assert not goal_of(sec, 'every sweep run')['met']
    assert not goal_of(sec, 'at least 40 comparable')['met']  # 39 comparable
