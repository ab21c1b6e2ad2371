#!/usr/bin/env python3
"""
Speed search (issue 13, item 3): bisect against lookahead, the cruise cap, planning the pattern.

The offline closed loop (dualstage_sim.closed_loop.run, what `simulate` runs, through
governed_run) on each pattern of config/patterns/ with config/default.yaml and five governors:
- bisect: speed_search bisect (the default before issue 13.3: the largest scale feasible for
  one step), with the cruise cap (cruise_cap_factor CAP_FACTOR = 1, the default before 13);
- bisect, no cap: the same with cruise_cap_factor 0, one plan (plan_cruise_cap_factor 0);
- lookahead: speed_search lookahead (dualstage_governor.speed_plan: the largest scale whose
  own plan stays feasible for lookahead_steps), with the cruise cap (one plan: the capped
  governor);
- lookahead, no cap, one plan: cruise_cap_factor 0 and no planning (the greedy search alone,
  the default before the whole-pattern planning);
- lookahead, no cap: the default (cruise_cap_factor 0, plan_cruise_cap_factor 1: the governor
  plans the pattern with and without the cap before step 0 and runs the faster plan,
  dualstage_governor.pattern_plan; the hold cap stays).
Then the capped governor against both no-cap ones on sweep cases of bench/sweep.py's pattern
families: DEFAULT_CASES_PER_FAMILY on the default machine (the cases the greedy search was
measured on, seeds 1300 + ...) and SCALED_CASES_PER_FAMILY on randomly scaled machines
(bench/sweep.py's scaled_params: every coarse and fine limit, inertia, damping and the
terminal box drawn; seeds SCALED_SEED0 + ..., never used to tune anything), SWEEP_POINTS
points each. Goals: every run within its limits (dualstage_sim.verdict: every plant-measured
ratio <= 1, every target reached), lookahead no slower than bisect on every pattern, and
removing the cap never slower (the planned governor, patterns and sweep cases). Planning's
wall time before step 0 is measured alone on each pattern (the default governor).

bench_section(quick) (bench/run_all.py): every pattern and every case, 2 workers; quick: grid
only, 1 case per family of each kind.
Usage: python3 bench/speed_search.py [--quick] [--workers 2] [--default-cases 3]
       [--scaled-cases 11]
"""

from __future__ import annotations

import argparse
from multiprocessing import Pool
from pathlib import Path
import sys
import tempfile
import time

import bench_paths  # noqa: F401 - puts the sources on sys.path

import numpy as np  # noqa: E402

from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import PatternError  # noqa: E402
from dualstage_governor.governor import Governor  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from governed_run import run_governed  # noqa: E402
from report_format import all_goals_met, goal, print_section, section, table  # noqa: E402
import sweep  # noqa: E402 - bench/sweep.py: its pattern families and scaled machines

from bench_paths import DEFAULT_PARAMS, PATTERN_DIR  # noqa: E402

PATTERNS = ('grid', 'random', 'irregular', 'dense_grid', 'sparse_jumps')
DEFAULT_WORKERS = 2
CAP_FACTOR = 1.0      # the cruise cap of the rows 'with the cap' (the default before issue 13)
CAP = 'lookahead'                          # the capped governor (one plan)
GREEDY = 'lookahead, no cap, one plan'     # no cap, the greedy search alone
PLANNED = 'lookahead, no cap'              # the default: no cap, the capped plan a candidate
# Governor overrides (on top of config/default.yaml) of each compared search.
MACHINES = {
    'bisect': {'speed_search': 'bisect', 'cruise_cap_factor': CAP_FACTOR},
    'bisect, no cap': {'speed_search': 'bisect', 'cruise_cap_factor': 0.0,
                       'plan_cruise_cap_factor': 0.0},
    CAP: {'speed_search': 'lookahead', 'cruise_cap_factor': CAP_FACTOR},
    GREEDY: {'speed_search': 'lookahead', 'cruise_cap_factor': 0.0,
             'plan_cruise_cap_factor': 0.0},
    PLANNED: {'speed_search': 'lookahead', 'cruise_cap_factor': 0.0,
              'plan_cruise_cap_factor': CAP_FACTOR},
}
SWEEP_MACHINES = (CAP, GREEDY, PLANNED)
SWEEP_POINTS = (5, 40)              # [-] points per sweep pattern
# Sweep cases on the default machine (not scaled): where the greedy search was measured.
DEFAULT_CASES_PER_FAMILY = 3
DEFAULT_SEED0 = 1300                # case seeds DEFAULT_SEED0 + 10 family + case
# Sweep cases on randomly scaled machines (bench/sweep.py's scaled_params), not used to tune.
SCALED_CASES_PER_FAMILY = 11
SCALED_SEED0 = 26130                # case seeds SCALED_SEED0 + 100 family + case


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


def _run_sweep(job: tuple[str, str, int, str]) -> dict:
    """Run one sweep case with one search; a case the loader refuses is reported so."""
    kind, family, seed, machine = job
    name = f'{family} #{seed}'
    with tempfile.TemporaryDirectory(prefix='speed_search_') as tmp:
        if kind == 'scaled':
            return _run_scaled(family, seed, machine, Path(tmp))
        path, n = sweep_pattern(family, seed, Path(tmp))
        try:
            r = run_governed(DEFAULT_PARAMS, path, MACHINES[machine], name, machine,
                             'speed_search sweep')
        except PatternError as exc:
            return {'pattern': name, 'machine': machine, 'refused': str(exc), 'points': n,
                    'kind': kind}
    return {**r, 'points': n, 'kind': kind}


def _run_scaled(family: str, seed: int, machine: str, work: Path) -> dict:
    """Run one case on a scaled machine (bench/sweep.py's run_case) with one search."""
    base = load_params_yaml(DEFAULT_PARAMS)
    base.update({f'governor.{k}': v for k, v in MACHINES[machine].items()})
    t0 = time.perf_counter()
    rec = sweep.run_case(family, seed, base, work, points=SWEEP_POINTS)
    name = f'{family} #{seed}'
    out = {'pattern': name, 'machine': machine, 'points': rec['points'], 'kind': 'scaled',
           'wall_s': time.perf_counter() - t0}
    if rec['outcome'] in ('refused', 'unclear-refusal'):
        return {**out, 'refused': rec.get('message', '')}
    ok = rec['outcome'] == 'ok'
    print(f'speed_search scaled: {name} / {machine}: {rec["metrics"]["inspection_time_s"]} s, '
          f'{rec["outcome"]}', file=sys.stderr, flush=True)
    return {**out, 'metrics': rec['metrics'], 'ok': ok, 'end': rec['outcome'],
            'problems': [] if ok else [rec['outcome']]}


def sweep_jobs(default_per_family: int, scaled_per_family: int) -> list[tuple]:
    """Return the sweep jobs (kind, family, seed, machine), every case with every search."""
    jobs = [('default', f, DEFAULT_SEED0 + 10 * k + i, m) for k, f in enumerate(sweep.FAMILIES)
            for i in range(default_per_family) for m in SWEEP_MACHINES]
    jobs += [('scaled', f, SCALED_SEED0 + 100 * k + i, m) for k, f in enumerate(sweep.FAMILIES)
             for i in range(scaled_per_family) for m in SWEEP_MACHINES]
    return jobs


def planning_times(patterns: tuple[str, ...]) -> list[dict]:
    """Plan each pattern with the default governor, alone; return what planning did."""
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    out = []
    for p in patterns:
        pattern = scenario.load_pattern(PATTERN_DIR / f'{p}.csv')
        t0 = time.perf_counter()
        gov = Governor(scenario.plant, scenario.governor, pattern, progress=lambda line: None)
        wall = time.perf_counter() - t0
        plan = gov.plan
        out.append({'pattern': p, 'wall_s': wall, 'plan_wall_s': plan.wall_s,
                    'chosen': plan.outcomes[plan.chosen].label,
                    'outcomes': [{'label': o.label, 'done_s': o.done_s, 'steps': o.steps,
                                  'end': o.end, 'wall_s': o.wall_s} for o in plan.outcomes]})
    return out


def measure(patterns: tuple[str, ...], workers: int,
            default_per_family: int = DEFAULT_CASES_PER_FAMILY,
            scaled_per_family: int = SCALED_CASES_PER_FAMILY
            ) -> tuple[dict, dict, float, list[dict]]:
    """Return ({(pattern, machine): run}, {(case, machine): sweep run}, wall [s], plans)."""
    t0 = time.perf_counter()
    jobs = [(p, m) for p in patterns for m in MACHINES]
    extra = sweep_jobs(default_per_family, scaled_per_family)
    if workers > 1:
        with Pool(workers) as pool:
            results = pool.map(_run, jobs, chunksize=1)
            swept = pool.map(_run_sweep, extra, chunksize=1)
    else:
        results = [_run(j) for j in jobs]
        swept = [_run_sweep(j) for j in extra]
    wall = time.perf_counter() - t0
    plans = planning_times(patterns)         # alone: no pool beside it
    return ({(r['pattern'], r['machine']): r for r in results},
            {(r['pattern'], r['machine']): r for r in swept}, wall, plans)


def _t(runs: dict, p: str, m: str) -> float | None:
    return runs[(p, m)]['metrics']['inspection_time_s']


def _change(with_cap: float | None, without: float | None) -> str:
    if with_cap is None or without is None:
        return '-'
    return f'{100.0 * (without / with_cap - 1.0):+.1f} %'


def _cap_rows(runs: dict, patterns: tuple[str, ...], swept: dict) -> tuple[list, dict, list]:
    """Return (rows, {machine: slower cases}, not comparable cases): cap against no cap."""
    rows, skipped = [], []
    slower: dict[str, list] = {GREEDY: [], PLANNED: []}
    cases = [(p, runs, 'config/patterns', None) for p in patterns]
    cases += [(name, swept, swept[(name, CAP)]['kind'], swept[(name, CAP)].get('points'))
              for name in dict.fromkeys(k[0] for k in swept)]
    for name, src, kind, points in cases:
        rs = {m: src[(name, m)] for m in SWEEP_MACHINES}
        if any('refused' in r for r in rs.values()):
            rows.append([name, kind, points, None, None, None, '-', '-',
                         'refused by the loader: ' + next(
                             r['refused'] for r in rs.values() if 'refused' in r)[:80]])
            skipped.append(name)
            continue
        t = {m: r['metrics']['inspection_time_s'] for m, r in rs.items()}
        ok = all(r['ok'] for r in rs.values())
        if points is None:
            points = rs[CAP]['metrics']['points_total']
        note = '' if ok else 'limits: ' + '; '.join(
            f'{m}: {", ".join(r["problems"]) or r["end"]}' for m, r in rs.items()
            if not r['ok'])
        rows.append([name, kind, points] + [None if t[m] is None else round(t[m], 3)
                                            for m in SWEEP_MACHINES]
                    + [_change(t[CAP], t[GREEDY]), _change(t[CAP], t[PLANNED]), note])
        if not ok or any(v is None for v in t.values()):
            skipped.append(name)
            continue
        for m in (GREEDY, PLANNED):
            if t[m] > t[CAP]:
                slower[m].append((name, t[m] / t[CAP] - 1.0))
    return rows, slower, skipped


def _slower_text(cases: list) -> str:
    return ', '.join(f'{n} {100 * c:+.1f} %' for n, c in cases)


def make_section(runs: dict, patterns: tuple[str, ...], wall_s: float, workers: int,
                 swept: dict | None = None, plans: list[dict] | None = None) -> dict:
    """Build the bench section from the measurements."""
    swept = swept or {}
    cols = ['pattern'] + [f'{m} [s]' for m in MACHINES] + [
        'bisect: cap removed', 'lookahead: cap removed (planned)', 'lookahead / bisect']
    rows = []
    for p in patterns:
        t = {m: _t(runs, p, m) for m in MACHINES}
        ratio = round(t[CAP] / t['bisect'], 3) if t[CAP] and t['bisect'] else None
        rows.append([p] + [None if t[m] is None else round(t[m], 3) for m in MACHINES]
                    + [_change(t['bisect'], t['bisect, no cap']),
                       _change(t[CAP], t[PLANNED]), ratio])
    notes = [f'{len(runs) + len(swept)} closed-loop runs in {wall_s:.1f} s wall on {workers} '
             'worker(s); config/default.yaml with the governor overrides named in the column '
             f'(the cap: cruise_cap_factor {CAP_FACTOR:g}, the default before issue 13; no cap: '
             '0, the default now; one plan: plan_cruise_cap_factor 0; planned: '
             f'plan_cruise_cap_factor {CAP_FACTOR:g}, the default).',
             'cap removed: change of the inspection time (+ slower). lookahead keeps the hold '
             'cap (the fine stage\'s a_max,f) without the cruise cap.']
    tables = [table('Inspection time per speed search (closed loop)', cols, rows, notes)]
    cap_rows, slower, skipped = _cap_rows(runs, patterns, swept)
    n_cases = len(cap_rows) - len(skipped)
    kinds = {r['kind'] for r in swept.values()}
    n_scaled = len({k[0] for k, r in swept.items() if r['kind'] == 'scaled'
                    and k[0] not in skipped})
    tables.append(table(
        'The capped governor against no cap, one plan (greedy) and planned (the default)',
        ['case', 'from', 'points', 'cap [s]', 'no cap, one plan [s]', 'no cap, planned [s]',
         'cap removed, one plan', 'cap removed, planned', 'note'], cap_rows,
        [f'sweep: bench/sweep.py\'s pattern families ({", ".join(sweep.FAMILIES)}), '
         f'{SWEEP_POINTS[0]}-{SWEEP_POINTS[1]} points; default: the default machine, '
         f'{DEFAULT_CASES_PER_FAMILY} case(s) per family (seeds {DEFAULT_SEED0} + 10 family + '
         f'case, the cases the greedy search was measured on); scaled: a machine drawn per case '
         f'(bench/sweep.py scaled_params: limits, inertia, damping x log-uniform '
         f'[{sweep.SCALE_LO:g}, {sweep.SCALE_HI:g}], delta_pos and delta_vel drawn), seeds '
         f'{SCALED_SEED0} + 100 family + case, used to tune nothing.',
         f'no cap slower than the cap in {n_cases} comparable cases: one plan '
         f'{len(slower[GREEDY])}, planned {len(slower[PLANNED])}'
         + (f' (not comparable: {len(skipped)}, refused by the loader or out of a limit)'
            if skipped else '') + '.']))
    if plans:
        plan_rows = []
        for pl in plans:
            o = {x['label']: x for x in pl['outcomes']}
            plan_rows.append([pl['pattern']] + [
                (f'{x["done_s"]:.3f}' if x['done_s'] is not None else x['end'])
                + f' ({x["steps"]} steps, {x["wall_s"]:.2f} s)' for x in o.values()]
                + [pl['chosen'], round(pl['plan_wall_s'], 2), round(pl['wall_s'], 2)])
        labels = list({x['label']: None for x in plans[0]['outcomes']})
        tables.append(table(
            'Planning before step 0 (default governor, alone): candidates and wall time',
            ['pattern'] + [f'{lab}: planned time [s] (steps, wall)' for lab in labels]
            + ['run', 'planning wall [s]', 'constructor wall [s]'], plan_rows,
            ['planned time: ref on the last target plus its dwell (the inspection time of the '
             'plan); pruned: stopped once its committed ref passed the best time (it could '
             'only be slower). The constructor then commits steps 1..N of the chosen plan; '
             'steps afterwards cost what they cost without planning.']))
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
    slower_b = [p for p in patterns if _t(runs, p, CAP) > _t(runs, p, 'bisect')]
    goals.append(goal('lookahead no slower than bisect (with the cap) on every pattern',
                      f'{len(patterns) - len(slower_b)}/{len(patterns)} patterns',
                      not slower_b, ', '.join(slower_b)))
    worst = max((c for _, c in slower[PLANNED]), default=0.0)
    worst_g = max((c for _, c in slower[GREEDY]), default=0.0)
    goals.append(goal('lookahead: removing the cruise cap never makes a case slower (the '
                      'default, planned; the patterns and the sweep cases)',
                      f'slower in {len(slower[PLANNED])}/{n_cases} cases, worst '
                      f'{100 * worst:+.1f} % (one plan: {len(slower[GREEDY])}, worst '
                      f'{100 * worst_g:+.1f} %)', not slower[PLANNED],
                      ('slower: ' + _slower_text(slower[PLANNED])) if slower[PLANNED] else
                      ('one plan slower: ' + _slower_text(slower[GREEDY]))
                      if slower[GREEDY] else ''))
    if 'scaled' in kinds:
        goals.append(goal('at least 40 comparable sweep cases on scaled machines',
                          f'{n_scaled} cases', n_scaled >= 40))
    data = {'runs': [runs[k] for k in sorted(runs)],
            'sweep': [swept[k] for k in sorted(swept)], 'planning': plans or []}
    return section('speed_search', 'Speed search: bisect, lookahead, planning the pattern '
                   '(issue 13.3)', tables, goals, data)


def bench_section(quick: bool = False) -> dict:
    """Measure every search on every pattern and the sweep cases (quick: grid, 1 case each)."""
    patterns = ('grid',) if quick else PATTERNS
    runs, swept, wall, plans = measure(
        patterns, DEFAULT_WORKERS, 1 if quick else DEFAULT_CASES_PER_FAMILY,
        1 if quick else SCALED_CASES_PER_FAMILY)
    return make_section(runs, patterns, wall, DEFAULT_WORKERS, swept, plans)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, measure, print the section; exit 1 if a goal is not met."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--quick', action='store_true', help='grid only, 1 sweep case each')
    parser.add_argument('--workers', type=int, default=DEFAULT_WORKERS)
    parser.add_argument('--default-cases', type=int, default=DEFAULT_CASES_PER_FAMILY,
                        help='sweep cases per family on the default machine (0: none)')
    parser.add_argument('--scaled-cases', type=int, default=SCALED_CASES_PER_FAMILY,
                        help='sweep cases per family on scaled machines (0: none)')
    args = parser.parse_args(argv)
    patterns = ('grid',) if args.quick else PATTERNS
    runs, swept, wall, plans = measure(patterns, args.workers,
                                       1 if args.quick else args.default_cases,
                                       1 if args.quick else args.scaled_cases)
    sec = make_section(runs, patterns, wall, args.workers, swept, plans)
    print_section(sec)
    return 0 if all_goals_met(sec) else 1


if __name__ == '__main__':
    raise SystemExit(main())
