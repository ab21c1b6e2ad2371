"""The goals of bench/throughput.py (issue 13.5) are computed from the runs, never typed in."""

from pathlib import Path
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import throughput  # noqa: E402

PATTERNS = ('grid', 'random')
MACHINES = ('ours', 'paper', 'optimized')


def fake_run(pattern, machine, time_s, ok=True, reached=None, total=10):
    metrics = {k: 0.5 for k in throughput.RATIO_KEYS}
    metrics.update(inspection_time_s=time_s, points_total=total,
                   points_reached=total if reached is None else reached)
    return {'pattern': pattern, 'machine': machine, 'metrics': metrics, 'ok': ok,
            'end': 'finished', 'problems': [] if ok else ['targets reached'], 'wall_s': 1.0}


def fake_bounds():
    bound = {'inspection_time_s': 2.0, 'max_fine_stroke_ratio': 20.0, 'points_total': 10}
    return {p: {'fine_only': dict(bound), 'coarse_only': dict(bound)} for p in PATTERNS}


def section(grid_s, random_s, optimized_s, gov_p99_s=1e-3, mpc_mean_s=0.3e-3, ok=True,
            paper_s=16.0):
    runs = {('grid', 'ours'): fake_run('grid', 'ours', grid_s, ok),
            ('grid', 'paper'): fake_run('grid', 'paper', paper_s, False, reached=3),
            ('random', 'ours'): fake_run('random', 'ours', random_s),
            ('random', 'paper'): fake_run('random', 'paper', 30.0),
            ('random', 'optimized'): fake_run('random', 'optimized', optimized_s)}
    timing = {'pattern': 'grid', 'ts_s': 0.025, 'governor_p99_s': gov_p99_s,
              'mpc_mean_s': mpc_mean_s, 'mpc_p50_s': mpc_mean_s, 'mpc_cpu_mean_s': mpc_mean_s,
              'mpc_iterations_per_axis': 8.0, 'mpc_n': 40, 'load_avg_1min': [1.0, 1.0]}
    return throughput.make_section(runs, fake_bounds(), PATTERNS, MACHINES, 1.0, 1, timing)


def met(sec, start):
    found = [g['met'] for g in sec['goals'] if g['goal'].startswith(start)]
    assert len(found) == 1, (start, [g['goal'] for g in sec['goals']])
    return found[0]


def test_every_issue_13_goal_is_met_by_runs_that_meet_it():
    sec = section(8.9, 20.0, 13.0)
    assert met(sec, 'grid: ours <= 9.0 s')
    assert met(sec, 'grid: ours >= 20% faster')
    assert met(sec, 'random: ours >= 20% faster')
    assert met(sec, 'random.csv: visit_order optimized')
    assert met(sec, 'grid: ours >= 44% below')
    assert met(sec, 'grid: the ratio to the fine-only bound reported')
    assert met(sec, 'grid: governor p99')
    assert met(sec, 'grid: MPC OSQP mean')


@pytest.mark.parametrize('change,goal', [
    ({'grid_s': 9.1}, 'grid: ours <= 9.0 s'),
    ({'grid_s': 10.2}, 'grid: ours >= 20% faster'),      # 12.68 s x 0.8 = 10.144 s
    ({'random_s': 21.0}, 'random: ours >= 20% faster'),  # 26.154 s x 0.8 = 20.92 s
    ({'optimized_s': 14.1}, 'random.csv: visit_order optimized'),   # 0.7 x 20 s
    ({'gov_p99_s': 6.3e-3}, 'grid: governor p99'),
    ({'mpc_mean_s': 0.51e-3}, 'grid: MPC OSQP mean'),
    ({'ok': False}, 'grid: ours <= 9.0 s'),             # fast, but a limit broken
])
def test_each_goal_fails_when_its_number_misses(change, goal):
    args = {'grid_s': 8.9, 'random_s': 20.0, 'optimized_s': 13.0, **change}
    assert not met(section(**args), goal)


def test_a_bound_row_is_named_analytic_and_not_judged():
    sec = section(8.9, 20.0, 13.0, paper_s=9.5)
    rows = sec['tables'][0]['rows']
    bound_rows = [r for r in rows if r[1].endswith('bound')]
    assert bound_rows and all(r[4] == 'n/a (analytic bound)' for r in bound_rows)
    paper = next(g for g in sec['goals'] if 'shorter than paper' in g['goal'])
    assert not paper['met'] and '3/10 targets' in paper['why']   # paper missed targets
