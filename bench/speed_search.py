#!/usr/bin/env python3
"""
Speed search (issue 13, item 3): bisect against lookahead, with and without the cruise cap.

The offline closed loop (dualstage_sim.closed_loop.run, what `simulate` runs) on each pattern
of config/patterns/ with config/default.yaml and four governors:
- bisect: speed_search bisect (the default before issue 13.3: the largest scale feasible for
  one step, with the cruise cap);
- bisect, no cap: the same with cruise_cap_factor 0;
- lookahead: speed_search lookahead (dualstage_governor.speed_plan, the default: the largest
  scale whose own plan stays feasible for lookahead_steps), with the cruise cap;
- lookahead, no cap: the same with cruise_cap_factor 0 (the hold cap stays).
Each row gives the inspection time per search and what removing the cap changes; the
goals: every run within its limits (every plant-measured ratio <= 1, every target reached),
lookahead no slower than bisect on every pattern, with and without the cap, and removing
the cap never slower with lookahead.

bench_section(quick) (bench/run_all.py): every pattern, 2 workers; quick: grid only.
Usage: python3 bench/speed_search.py [--quick] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
from multiprocessing import Pool
import sys
import time

import bench_paths  # noqa: F401 - puts the sources on sys.path

from dualstage_sim.closed_loop import run  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from report_format import all_goals_met, goal, print_section, section, table  # noqa: E402
from throughput import limits_met  # noqa: E402

from bench_paths import DEFAULT_PARAMS, PATTERN_DIR  # noqa: E402

PATTERNS = ('grid', 'random', 'irregular', 'dense_grid', 'sparse_jumps')
DEFAULT_WORKERS = 2
# Governor overrides (on top of config/default.yaml) of each compared search.
MACHINES = {
    'bisect': {'speed_search': 'bisect'},
    'bisect, no cap': {'speed_search': 'bisect', 'cruise_cap_factor': 0.0},
    'lookahead': {'speed_search': 'lookahead'},
    'lookahead, no cap': {'speed_search': 'lookahead', 'cruise_cap_factor': 0.0},
}


def _run(job: tuple[str, str]) -> dict:
    """Run one search on one pattern; return what the table needs."""
    pattern_name, machine = job
    base = Scenario.from_yaml(DEFAULT_PARAMS)
    scenario = dataclasses.replace(base, governor=dataclasses.replace(
        base.governor, **MACHINES[machine]))
    pattern = scenario.load_pattern(PATTERN_DIR / f'{pattern_name}.csv')
    t0 = time.perf_counter()
    result = run(scenario, pattern, progress=False)
    wall = time.perf_counter() - t0
    m = result.metrics
    print(f'speed_search: {pattern_name} / {machine}: {m["inspection_time_s"]} s, '
          f'{m["points_reached"]}/{m["points_total"]} targets, {wall:.1f} s wall',
          file=sys.stderr, flush=True)
    return {'pattern': pattern_name, 'machine': machine, 'metrics': m,
            'ok': result.finished and limits_met(m), 'wall_s': wall}


def measure(patterns: tuple[str, ...], workers: int) -> tuple[dict, float]:
    """Return ({(pattern, machine): run dict}, wall [s])."""
    t0 = time.perf_counter()
    jobs = [(p, m) for p in patterns for m in MACHINES]
    if workers > 1:
        with Pool(workers) as pool:
            results = pool.map(_run, jobs, chunksize=1)
    else:
        results = [_run(j) for j in jobs]
    return {(r['pattern'], r['machine']): r for r in results}, time.perf_counter() - t0


def _t(runs: dict, p: str, m: str) -> float | None:
    return runs[(p, m)]['metrics']['inspection_time_s']


def _change(with_cap: float | None, without: float | None) -> str:
    if with_cap is None or without is None:
        return '-'
    return f'{100.0 * (without / with_cap - 1.0):+.1f} %'


def make_section(runs: dict, patterns: tuple[str, ...], wall_s: float, workers: int) -> dict:
    """Build the bench section from the measurements."""
    cols = ['pattern'] + [f'{m} [s]' for m in MACHINES] + [
        'bisect: cap removed', 'lookahead: cap removed', 'lookahead / bisect']
    rows = []
    for p in patterns:
        t = {m: _t(runs, p, m) for m in MACHINES}
        ratio = round(t['lookahead'] / t['bisect'], 3) if t['lookahead'] and t['bisect'] \
            else None
        rows.append([p] + [None if t[m] is None else round(t[m], 3) for m in MACHINES]
                    + [_change(t['bisect'], t['bisect, no cap']),
                       _change(t['lookahead'], t['lookahead, no cap']), ratio])
    notes = [f'{len(runs)} closed-loop runs in {wall_s:.1f} s wall on {workers} worker(s); '
             'config/default.yaml with the governor overrides named in the column.',
             'cap removed: cruise_cap_factor 0, change of the inspection time (+ slower). '
             'lookahead keeps the hold cap (the fine stage\'s a_max,f) without the cruise cap.']
    tables = [table('Inspection time per speed search (closed loop)', cols, rows, notes)]
    goals = []
    bad = [f'{p} / {m}' for (p, m), r in runs.items() if not r['ok']]
    goals.append(goal('every run: every plant-measured limit held, every target reached',
                      f'{len(runs) - len(bad)}/{len(runs)} runs', not bad,
                      ', '.join(bad)))
    slower = [p for p in patterns if _t(runs, p, 'lookahead') > _t(runs, p, 'bisect')]
    goals.append(goal('lookahead no slower than bisect (with the cap) on every pattern',
                      f'{len(patterns) - len(slower)}/{len(patterns)} patterns', not slower,
                      ', '.join(slower)))
    slower = [p for p in patterns
              if _t(runs, p, 'lookahead, no cap') > _t(runs, p, 'bisect')]
    goals.append(goal('lookahead without the cap no slower than bisect with it, every pattern',
                      f'{len(patterns) - len(slower)}/{len(patterns)} patterns', not slower,
                      ', '.join(f'{p}: {_t(runs, p, "lookahead, no cap"):.3f} s against '
                                f'{_t(runs, p, "bisect"):.3f} s' for p in slower)))
    worst = max(_t(runs, p, 'lookahead, no cap') / _t(runs, p, 'lookahead') - 1.0
                for p in patterns)
    worst_b = max(_t(runs, p, 'bisect, no cap') / _t(runs, p, 'bisect') - 1.0
                  for p in patterns)
    goals.append(goal('lookahead: removing the cruise cap never makes a pattern slower',
                      f'worst {100 * worst:+.1f} % (bisect: {100 * worst_b:+.1f} %)',
                      worst <= 0.0,
                      '' if worst <= 0.0 else
                      'the search is still greedy per step (each step the fastest scale '
                      'its look-ahead admits): without the cap it commits other speeds on '
                      'some moves, and every later move starts from another state; the '
                      'differences go either way, a few % at most here'))
    return section('speed_search', 'Speed search: bisect against lookahead (issue 13.3)',
                   tables, goals, {'runs': [runs[k] for k in sorted(runs)]})


def bench_section(quick: bool = False) -> dict:
    """Measure every search on every pattern (quick: grid only), 2 workers."""
    patterns = ('grid',) if quick else PATTERNS
    runs, wall = measure(patterns, DEFAULT_WORKERS)
    return make_section(runs, patterns, wall, DEFAULT_WORKERS)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, measure, print the section; exit 1 if a goal is not met."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--quick', action='store_true', help='grid only')
    parser.add_argument('--workers', type=int, default=DEFAULT_WORKERS)
    args = parser.parse_args(argv)
    patterns = ('grid',) if args.quick else PATTERNS
    runs, wall = measure(patterns, args.workers)
    sec = make_section(runs, patterns, wall, args.workers)
    print_section(sec)
    return 0 if all_goals_met(sec) else 1


if __name__ == '__main__':
    raise SystemExit(main())
