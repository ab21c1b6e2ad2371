#!/usr/bin/env python3
"""
Speed search (issue 13, item 3): bisect against lookahead, with and without the cruise cap.

The offline closed loop (dualstage_sim.closed_loop.run, what `simulate` runs, through
governed_run) on each pattern of config/patterns/ with config/default.yaml and four governors:
- bisect: speed_search bisect (the default before issue 13.3: the largest scale feasible for
  one step), with the cruise cap (cruise_cap_factor CAP_FACTOR = 1, the default before 13);
- bisect, no cap: the same with cruise_cap_factor 0;
- lookahead: speed_search lookahead (dualstage_governor.speed_plan, the default: the largest
  scale whose own plan stays feasible for lookahead_steps), with the cruise cap;
- lookahead, no cap: the same with cruise_cap_factor 0 (the default; the hold cap stays).
Then lookahead with and without the cap on sweep cases: bench/sweep.py's pattern families on
the default machine (SWEEP_CASES_PER_FAMILY each, SWEEP_POINTS points), in one table with
the patterns, counting the cases where no cap is slower. Goals: every run within its limits
(dualstage_sim.verdict: every plant-measured ratio <= 1, every target reached), lookahead no
slower than bisect on every pattern, with and without the cap, and removing the cap never
slower with lookahead (patterns and sweep cases).

bench_section(quick) (bench/run_all.py): every pattern and 3 cases per family, 2 workers;
quick: grid only, 1 case per family.
Usage: python3 bench/speed_search.py [--quick] [--workers 2] [--sweep-cases 3]
"""

from __future__ import annotations

import argparse
from multiprocessing import Pool
from pathlib import Path
import tempfile
import time

import bench_paths  # noqa: F401 - puts the sources on sys.path

import numpy as np  # noqa: E402

from dualstage_common.pattern import PatternError  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from governed_run import run_governed  # noqa: E402
from report_format import all_goals_met, goal, print_section, section, table  # noqa: E402
import sweep  # noqa: E402 - bench/sweep.py: its pattern families

from bench_paths import DEFAULT_PARAMS, PATTERN_DIR  # noqa: E402

PATTERNS = ('grid', 'random', 'irregular', 'dense_grid', 'sparse_jumps')
DEFAULT_WORKERS = 2
CAP_FACTOR = 1.0      # the cruise cap of the rows 'with the cap' (the default before issue 13)
# Governor overrides (on top of config/default.yaml) of each compared search.
MACHINES = {
    'bisect': {'speed_search': 'bisect', 'cruise_cap_factor': CAP_FACTOR},
    'bisect, no cap': {'speed_search': 'bisect', 'cruise_cap_factor': 0.0},
    'lookahead': {'speed_search': 'lookahead', 'cruise_cap_factor': CAP_FACTOR},
    'lookahead, no cap': {'speed_search': 'lookahead', 'cruise_cap_factor': 0.0},
}
# Sweep cases: bench/sweep.py's pattern families on the default machine (not scaled), each
# with and without the cap (lookahead).
SWEEP_CASES_PER_FAMILY = 3
SWEEP_POINTS = (5, 40)              # [-] points per sweep pattern
SWEEP_SEED0 = 1300                  # case seeds SWEEP_SEED0 + i
SWEEP_MACHINES = ('lookahead', 'lookahead, no cap')


def _run(job: tuple[str, str]) -> dict:
    """Run one search on one pattern of config/patterns (governed_run.run_governed)."""
    pattern_name, machine = job
    return run_governed(DEFAULT_PARAMS, PATTERN_DIR / f'{pattern_name}.csv', MACHINES[machine],
                        pattern_name, machine, 'speed_search')


def sweep_pattern(family: str, seed: int, folder: Path) -> tuple[Path, int]:
    """Write the sweep case (family, seed) on the default machine as a CSV; return (path, n)."""
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    rng = np.random.default_rng(seed)
    n = int(rng.integers(SWEEP_POINTS[0], SWEEP_POINTS[1] + 1))
    half = min(0.8 * min(scenario.reach_m), sweep.MAX_HALF_EXTENT_M)
    d_f = min(f.stroke_m for f in scenario.plant.fine)
    pts, dwell = sweep.FAMILIES[family](rng, n, half, d_f)
    path = folder / f'{family}_{seed}.csv'
    path.write_text('x,y,dwell_s\n' + ''.join(f'{float(p[0])!r},{float(p[1])!r},{float(w)!r}\n'
                                              for p, w in zip(pts, dwell)))
    return path, len(pts)


def _run_sweep(job: tuple[str, int, str]) -> dict:
    """Run one sweep case with one search; a pattern the loader refuses is reported so."""
    family, seed, machine = job
    name = f'{family} #{seed}'
    with tempfile.TemporaryDirectory(prefix='speed_search_') as tmp:
        path, n = sweep_pattern(family, seed, Path(tmp))
        try:
            r = run_governed(DEFAULT_PARAMS, path, MACHINES[machine], name, machine,
                             'speed_search sweep')
        except PatternError as exc:
            return {'pattern': name, 'machine': machine, 'refused': str(exc), 'points': n}
    return {**r, 'points': n}


def sweep_jobs(per_family: int) -> list[tuple[str, int, str]]:
    """Return the sweep jobs: per_family cases of every family, each with both searches."""
    return [(f, SWEEP_SEED0 + 10 * k + i, m) for k, f in enumerate(sweep.FAMILIES)
            for i in range(per_family) for m in SWEEP_MACHINES]


def measure(patterns: tuple[str, ...], workers: int,
            per_family: int = SWEEP_CASES_PER_FAMILY) -> tuple[dict, dict, float]:
    """Return ({(pattern, machine): run}, {(case, machine): sweep run}, wall [s])."""
    t0 = time.perf_counter()
    jobs = [(p, m) for p in patterns for m in MACHINES]
    extra = sweep_jobs(per_family)
    if workers > 1:
        with Pool(workers) as pool:
            results = pool.map(_run, jobs, chunksize=1)
            swept = pool.map(_run_sweep, extra, chunksize=1)
    else:
        results = [_run(j) for j in jobs]
        swept = [_run_sweep(j) for j in extra]
    return ({(r['pattern'], r['machine']): r for r in results},
            {(r['pattern'], r['machine']): r for r in swept}, time.perf_counter() - t0)


def _t(runs: dict, p: str, m: str) -> float | None:
    return runs[(p, m)]['metrics']['inspection_time_s']


def _change(with_cap: float | None, without: float | None) -> str:
    if with_cap is None or without is None:
        return '-'
    return f'{100.0 * (without / with_cap - 1.0):+.1f} %'


def _cap_rows(runs: dict, patterns: tuple[str, ...], swept: dict) -> tuple[list, list, list]:
    """Return (rows, slower cases, not comparable cases) of lookahead with and without cap."""
    rows, slower, skipped = [], [], []
    cases = [(p, runs, 'config/patterns', None) for p in patterns]
    cases += [(name, swept, 'sweep', swept[(name, SWEEP_MACHINES[0])].get('points'))
              for name in dict.fromkeys(k[0] for k in swept)]
    for name, src, kind, points in cases:
        a, b = src[(name, 'lookahead')], src[(name, 'lookahead, no cap')]
        if 'refused' in a or 'refused' in b:
            rows.append([name, kind, points, None, None, '-', 'refused by the loader'])
            skipped.append(name)
            continue
        t_a, t_b = a['metrics']['inspection_time_s'], b['metrics']['inspection_time_s']
        ok = a['ok'] and b['ok']
        if points is None:
            points = a['metrics']['points_total']
        note = '' if ok else 'limits: ' + '; '.join(
            f'{m}: {", ".join(r["problems"]) or r["end"]}' for m, r in
            (('cap', a), ('no cap', b)) if not r['ok'])
        rows.append([name, kind, points, None if t_a is None else round(t_a, 3),
                     None if t_b is None else round(t_b, 3), _change(t_a, t_b), note])
        if not ok or t_a is None or t_b is None:
            skipped.append(name)
        elif t_b > t_a:
            slower.append((name, t_b / t_a - 1.0))
    return rows, slower, skipped


def make_section(runs: dict, patterns: tuple[str, ...], wall_s: float, workers: int,
                 swept: dict | None = None) -> dict:
    """Build the bench section from the measurements."""
    swept = swept or {}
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
    notes = [f'{len(runs) + len(swept)} closed-loop runs in {wall_s:.1f} s wall on {workers} '
             'worker(s); config/default.yaml with the governor overrides named in the column '
             f'(the cap: cruise_cap_factor {CAP_FACTOR:g}, the default before issue 13; no cap: '
             '0, the default now).',
             'cap removed: cruise_cap_factor 0, change of the inspection time (+ slower). '
             'lookahead keeps the hold cap (the fine stage\'s a_max,f) without the cruise cap.']
    tables = [table('Inspection time per speed search (closed loop)', cols, rows, notes)]
    cap_rows, slower, skipped = _cap_rows(runs, patterns, swept)
    n_cases = len(cap_rows) - len(skipped)
    tables.append(table(
        'Lookahead with and without the cruise cap: the patterns and the sweep families',
        ['case', 'from', 'points', 'cap [s]', 'no cap [s]', 'cap removed', 'note'], cap_rows,
        [f'sweep: bench/sweep.py\'s pattern families ({", ".join(sweep.FAMILIES)}), '
         f'{SWEEP_CASES_PER_FAMILY} case(s) each (seeds {SWEEP_SEED0} + 10 family + case), '
         f'{SWEEP_POINTS[0]}-{SWEEP_POINTS[1]} points within +-'
         f'{sweep.MAX_HALF_EXTENT_M * 1e3:g} mm, on the default machine (not scaled).',
         f'no cap slower in {len(slower)} of {n_cases} comparable cases'
         + (f' (not comparable: {len(skipped)}, a run refused or out of its limits)'
            if skipped else '') + '.']))
    goals = []
    bad = [f'{p} / {m}' for (p, m), r in runs.items() if not r['ok']]
    goals.append(goal('every run: every plant-measured limit held, every target reached',
                      f'{len(runs) - len(bad)}/{len(runs)} runs', not bad,
                      ', '.join(bad)))
    if swept:
        bad = [f'{p} / {m}' for (p, m), r in swept.items()
               if 'refused' not in r and not r['ok']]
        done = [k for k, r in swept.items() if 'refused' not in r]
        goals.append(goal('every sweep run: every plant-measured limit held, every target '
                          'reached', f'{len(done) - len(bad)}/{len(done)} runs', not bad,
                          ', '.join(bad)))
    slower_b = [p for p in patterns if _t(runs, p, 'lookahead') > _t(runs, p, 'bisect')]
    goals.append(goal('lookahead no slower than bisect (with the cap) on every pattern',
                      f'{len(patterns) - len(slower_b)}/{len(patterns)} patterns',
                      not slower_b, ', '.join(slower_b)))
    slower_b = [p for p in patterns
                if _t(runs, p, 'lookahead, no cap') > _t(runs, p, 'bisect')]
    goals.append(goal('lookahead without the cap no slower than bisect with it, every pattern',
                      f'{len(patterns) - len(slower_b)}/{len(patterns)} patterns',
                      not slower_b,
                      ', '.join(f'{p}: {_t(runs, p, "lookahead, no cap"):.3f} s against '
                                f'{_t(runs, p, "bisect"):.3f} s' for p in slower_b)))
    worst_b = max(_t(runs, p, 'bisect, no cap') / _t(runs, p, 'bisect') - 1.0
                  for p in patterns)
    worst = max((c for _, c in slower), default=0.0)
    goals.append(goal('lookahead: removing the cruise cap never makes a case slower '
                      '(the patterns and the sweep cases)',
                      f'slower in {len(slower)}/{n_cases} cases, worst {100 * worst:+.1f} % '
                      f'(bisect on the patterns: worst {100 * worst_b:+.1f} %)', not slower,
                      '' if not slower else
                      'slower: ' + ', '.join(f'{n} {100 * c:+.1f} %' for n, c in slower)
                      + '; the search is still greedy per step (each step the fastest scale '
                      'its look-ahead admits): with another speed limit it commits other '
                      'speeds on some moves, and every later move starts from another state'))
    data = {'runs': [runs[k] for k in sorted(runs)],
            'sweep': [swept[k] for k in sorted(swept)]}
    return section('speed_search', 'Speed search: bisect against lookahead (issue 13.3)',
                   tables, goals, data)


def bench_section(quick: bool = False) -> dict:
    """Measure every search on every pattern and the sweep cases (quick: grid, 1 case each)."""
    patterns = ('grid',) if quick else PATTERNS
    runs, swept, wall = measure(patterns, DEFAULT_WORKERS, 1 if quick else
                                SWEEP_CASES_PER_FAMILY)
    return make_section(runs, patterns, wall, DEFAULT_WORKERS, swept)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, measure, print the section; exit 1 if a goal is not met."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--quick', action='store_true', help='grid only, 1 sweep case each')
    parser.add_argument('--workers', type=int, default=DEFAULT_WORKERS)
    parser.add_argument('--sweep-cases', type=int, default=SWEEP_CASES_PER_FAMILY,
                        help='sweep cases per pattern family (0: none)')
    args = parser.parse_args(argv)
    patterns = ('grid',) if args.quick else PATTERNS
    runs, swept, wall = measure(patterns, args.workers, 1 if args.quick else args.sweep_cases)
    sec = make_section(runs, patterns, wall, args.workers, swept)
    print_section(sec)
    return 0 if all_goals_met(sec) else 1


if __name__ == '__main__':
    raise SystemExit(main())
