#!/usr/bin/env python3
"""
Throughput (issues 8 and 13): inspection time of our governor against the paper's and bounds.

For each pattern (config/patterns/grid.csv, the default, and the three made by
tools/make_patterns.py: random.csv, dense_grid.csv, sparse_jumps.csv) the offline closed loop
(governor + MPC + fine PID, dualstage_sim.closed_loop.run, through governed_run) runs with
- ours: the governor of config/default.yaml (speed_search lookahead, no cruise cap);
- before: bisect with the settings issue 8 started from (scale_growth 1.4, scale_rel_tol
  0.1, no cruise cap, no tick-aligned arrivals), for the before/after numbers;
- paper: Algorithm 1 as printed (speed_search paper: sigma = 0.9 from full speed each step);
- optimized (random.csv only): ours with governor.visit_order optimized (issue 13, item 4);
and the analytic bounds of dualstage_sim.baselines (not machines: no plant, nothing judged):
the fine-only lower bound (ref at the fine limits, stroke ignored) and the coarse-only machine
(bang-bang at the coarse limits). Each run row gives the inspection time, the targets reached
(beam within sim.target_tol_m at the arrival tick) and every plant-measured limit ratio
(metrics.RATIO_KEYS, above 1 is a broken limit), judged by dualstage_sim.verdict as `simulate`
does; a second table the ratios of ours to the others. Then, alone (no pool beside it), the
governor's time per step and the MPC's (OSQP, N = 40) on the default pattern (step_timing).

Goals, each computed from this run: issue 13's (grid <= 9.0 s; every pattern >= 20 % faster
than issue 13's today, TODAY_S; random.csv optimized <= 0.7x given; the ratio to the
fine-only bound; governor p99 per step < Ts/4; MPC OSQP mean at N = 40 <= 0.5 ms), issue
8's (ours >= 15 % shorter than paper, within 1.5x of the fine-only bound on grid), and for
ours and paper every limit held and every target reached on every pattern.

bench_section(quick) (bench/run_all.py): every pattern, 2 workers; quick: the default
pattern, ours and paper only. Usage: python3 bench/throughput.py [--quick] [--workers 2]
"""

from __future__ import annotations

import argparse
from multiprocessing import Pool
import os
import sys
import time

import bench_paths  # noqa: F401 - puts the sources on sys.path

import numpy as np  # noqa: E402

from dualstage_sim.baselines import coarse_only_bound, fine_only_bound  # noqa: E402
from dualstage_sim.metrics import RATIO_KEYS  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from governed_run import run_governed  # noqa: E402
from report_format import all_goals_met, goal, print_section, section, table  # noqa: E402
from step_timing import governor_step_times_s, mpc_solve_times_s  # noqa: E402

from bench_paths import DEFAULT_PARAMS  # noqa: E402
from bench_paths import PATTERN_DIR  # noqa: E402
PATTERNS = ('grid', 'random', 'dense_grid', 'sparse_jumps')   # grid: the default pattern
DEFAULT_PATTERN = 'grid'
DEFAULT_WORKERS = 2
# Governor overrides of each governed machine (on top of the params YAML).
MACHINES = {
    'ours': {},
    'before': {'speed_search': 'bisect', 'scale_growth': 1.4, 'scale_rel_tol': 0.1,
               'cruise_cap_factor': 0.0, 'align_arrivals': False,
               'plan_cruise_cap_factor': 0.0},      # one plan, as before issue 13.3
    'paper': {'speed_search': 'paper'},
    'optimized': {'visit_order': 'optimized'},
}
# Machines run on only some patterns: governor.visit_order optimized on random.csv (issue 13).
ONLY_ON = {'optimized': ('random',)}
GOAL_OPTIMIZED_RATIO = 0.7    # random.csv: optimized visiting order <= 0.7x the given order
GOAL_GRID_S = 9.0             # issue 13: the default grid in at most 9.0 s
GOAL_FASTER = 0.20            # issue 13: every pattern at least 20 % faster than 'today'
# 'Today' of issue 13 [s]: ours on each pattern when the issue was filed (issue 13 text: grid
# 12.68 s; bench/results.md of commit e2ed798, the throughput section before issue 13).
TODAY_S = {'grid': 12.68, 'random': 26.154, 'dense_grid': 10.444, 'sparse_jumps': 13.062}
# issue 13: grid at least 44 % below the paper-faithful governor's 16.10 s of the issue text
PAPER_FAITHFUL_TODAY_S = 16.10
GOAL_BELOW_PAPER_TODAY = 0.44
GOAL_GOVERNOR_P99_TS = 0.25   # the governor's p99 time per step below Ts / 4
GOAL_MPC_MEAN_S = 0.5e-3      # the MPC's OSQP mean per step (both axes) at N = 40
MPC_N = 40                    # the paper's horizon
GOAL_SHORTER = 0.15           # ours at least 15 % shorter than paper (default pattern)
GOAL_FINE_ONLY_FACTOR = 1.5   # ours within 1.5x of the fine-only bound (default pattern)


def _run(job: tuple[str, str, str]) -> dict:
    """Run one governed machine on one pattern (governed_run.run_governed)."""
    params, pattern_name, machine = job
    return run_governed(params, PATTERN_DIR / f'{pattern_name}.csv', MACHINES[machine],
                        pattern_name, machine, 'throughput')


def _bounds(params: str, pattern_name: str) -> dict:
    scenario = Scenario.from_yaml(params)
    pattern = scenario.load_pattern(PATTERN_DIR / f'{pattern_name}.csv')
    a = fine_only_bound(scenario.plant, pattern)
    b = coarse_only_bound(scenario.plant, pattern)
    return {'fine_only': {'inspection_time_s': a.inspection_time_s,
                          'max_fine_stroke_ratio': a.max_fine_stroke_ratio,
                          'points_total': len(pattern)},
            'coarse_only': {'inspection_time_s': b.inspection_time_s,
                            'max_fine_stroke_ratio': b.max_fine_stroke_ratio,
                            'points_total': len(pattern)}}


def measure(params: str, patterns: tuple[str, ...], machines: tuple[str, ...],
            workers: int) -> tuple[dict, dict, float]:
    """Return (runs {(pattern, machine): run dict}, bounds {pattern: ...}, wall [s])."""
    t0 = time.perf_counter()
    jobs = [(params, p, m) for p in patterns for m in machines
            if p in ONLY_ON.get(m, patterns)]
    if workers > 1:
        with Pool(workers) as pool:
            results = pool.map(_run, jobs, chunksize=1)
    else:
        results = [_run(j) for j in jobs]
    runs = {(r['pattern'], r['machine']): r for r in results}
    bounds = {p: _bounds(params, p) for p in patterns}
    return runs, bounds, time.perf_counter() - t0


def measure_timing(params: str, pattern_name: str = DEFAULT_PATTERN) -> dict:
    """Time the governor per step and the MPC (OSQP, N = 40) per step, alone, on a pattern."""
    path = PATTERN_DIR / f'{pattern_name}.csv'
    load0 = os.getloadavg()[0]
    print(f'throughput: timing the governor and the MPC on {pattern_name}', file=sys.stderr,
          flush=True)
    gov = governor_step_times_s(params, path)
    mpc, mpc_cpu, iters = mpc_solve_times_s(params, path, MPC_N)
    return {'pattern': pattern_name, 'ts_s': Scenario.from_yaml(params).plant.timing.ts_s,
            'governor_steps': int(gov.size), 'governor_mean_s': float(gov.mean()),
            'governor_p99_s': float(np.percentile(gov, 99)),
            'governor_max_s': float(gov.max()), 'mpc_n': MPC_N, 'mpc_steps': int(mpc.size),
            'mpc_mean_s': float(mpc.mean()), 'mpc_p50_s': float(np.median(mpc)),
            'mpc_p99_s': float(np.percentile(mpc, 99)), 'mpc_iterations_per_axis': iters,
            'mpc_cpu_mean_s': float(mpc_cpu.mean()),
            'load_avg_1min': [load0, os.getloadavg()[0]]}


def _r3(value: float | None) -> float | None:
    return None if value is None else round(float(value), 3)


def make_section(runs: dict, bounds: dict, patterns: tuple[str, ...],
                 machines: tuple[str, ...], wall_s: float, workers: int,
                 timing: dict | None = None) -> dict:
    """Build the bench section from the measurements (timing: measure_timing's)."""
    cols = (['pattern', 'machine', 'inspection [s]', 'points', 'limits met']
            + [k.replace('max_', '').replace('_ratio', '') for k in RATIO_KEYS])
    rows, ratio_rows = [], []
    for p in patterns:
        for mach in machines:
            if (p, mach) not in runs:
                continue
            r = runs[(p, mach)]
            m = r['metrics']
            rows.append([p, mach, _r3(m['inspection_time_s']),
                         f'{m["points_reached"]}/{m["points_total"]}',
                         'yes' if r['ok'] else 'NO (' + '; '.join(
                             [r['end']] + r['problems']) + ')'] +
                        [_r3(m[k]) for k in RATIO_KEYS])
        for name in ('fine_only', 'coarse_only'):
            b = bounds[p][name]
            rows.append([p, name.replace('_', '-') + ' bound', _r3(b['inspection_time_s']),
                         f'-/{b["points_total"]}', 'n/a (analytic bound)']
                        + [_r3(b['max_fine_stroke_ratio']) if k == 'max_fine_stroke_ratio'
                           else None for k in RATIO_KEYS])
        ours = runs[(p, 'ours')]['metrics']['inspection_time_s']
        line = [p, _r3(ours)]
        for mach in ('paper', 'before'):
            other = runs[(p, mach)]['metrics']['inspection_time_s'] \
                if (p, mach) in runs else None
            line.append(_r3(ours / other) if ours and other else None)
        for name in ('fine_only', 'coarse_only'):
            line.append(_r3(ours / bounds[p][name]['inspection_time_s']) if ours else None)
        ratio_rows.append(line)
        if (p, 'optimized') in runs:
            opt = runs[(p, 'optimized')]['metrics']['inspection_time_s']
            line = [f'{p} (optimized)', _r3(opt), None, None]
            for name in ('fine_only', 'coarse_only'):
                line.append(None)
            line.append(_r3(opt / ours) if opt and ours else None)
            ratio_rows.append(line)
    for line in ratio_rows:
        if len(line) == 6:
            line.append(None)
    notes = [f'{len(runs)} closed-loop runs in {wall_s:.1f} s wall on {workers} worker(s).',
             'points: targets whose beam error at the arrival tick is within '
             'sim.target_tol_m; limits met: dualstage_sim.verdict on the run\'s metrics, as '
             '`simulate` judges a run: finished, every limit ratio <= 1 measured on the '
             'plants\' own trajectories (inside ticks), every target reached, no MPC step '
             'unsolved.',
             'ours: config/default.yaml; before: the bisect settings issue 8 started from '
             '(scale_growth 1.4, scale_rel_tol 0.1, no cruise cap, no tick-aligned arrivals); '
             'paper: speed_search paper (Algorithm 1, sigma 0.9 from full speed each step); '
             'optimized: ours with governor.visit_order optimized (random.csv only; the '
             'bounds are those of the file order).',
             'A bound row is not a machine: no plant, no MPC, no closed loop. It is analytic '
             '(dualstage_sim.baselines): a time that no machine with these limits can beat '
             '(fine-only: ref at the fine limits, stroke ignored) or the coarse stage alone '
             '(bang-bang at its limits). Only its stroke ratio is defined (fine-only ignores '
             'the stroke: its ratio is the pattern extent over d_max,f); it is not judged.']
    tables = [table('Inspection time and limit ratios per pattern', cols, rows, notes),
              table('Ratios of inspection times (ours / other)',
                    ['pattern', 'ours [s]', 'ours/paper', 'ours/before', 'ours/fine-only',
                     'ours/coarse-only', 'optimized/given'], ratio_rows)]
    goals = []
    d = DEFAULT_PATTERN
    if (d, 'ours') in runs and (d, 'paper') in runs:
        t_o = runs[(d, 'ours')]['metrics']['inspection_time_s']
        t_p = runs[(d, 'paper')]['metrics']['inspection_time_s']
        if t_o is not None and t_p is not None:
            gain = 1.0 - t_o / t_p
            r_p = runs[(d, 'paper')]
            mp = r_p['metrics']
            why = f'only {gain:.1%} shorter on this run'
            if not r_p['ok']:
                why += (f'; paper\'s run is not a finished inspection: it reached '
                        f'{mp["points_reached"]}/{mp["points_total"]} targets (its time '
                        'counts the targets it missed as visited)')
            goals.append(goal(f'ours >= {GOAL_SHORTER:.0%} shorter than paper ({d}, this run)',
                              f'{gain:.1%} shorter ({t_o:.3f} s vs {t_p:.3f} s)',
                              gain >= GOAL_SHORTER, '' if gain >= GOAL_SHORTER else why))
    if (d, 'ours') in runs and runs[(d, 'ours')]['metrics']['inspection_time_s']:
        r = runs[(d, 'ours')]
        t_o = r['metrics']['inspection_time_s']
        gain = 1.0 - t_o / PAPER_FAITHFUL_TODAY_S
        met = r['ok'] and gain >= GOAL_BELOW_PAPER_TODAY
        goals.append(goal(f'{d}: ours >= {GOAL_BELOW_PAPER_TODAY:.0%} below issue 13\'s '
                          f'paper-faithful {PAPER_FAITHFUL_TODAY_S} s',
                          f'{gain:.1%} below ({t_o:.3f} s)', met,
                          '' if met else ('limits not met' if not r['ok'] else 'too slow')))
        t_f = bounds[d]['fine_only']['inspection_time_s']
        if t_o is not None:
            met = t_o <= GOAL_FINE_ONLY_FACTOR * t_f
            goals.append(goal(
                f'ours <= {GOAL_FINE_ONLY_FACTOR}x the fine-only bound ({d})',
                f'{t_o / t_f:.2f}x ({t_o:.3f} s vs {t_f:.3f} s)', met,
                '' if met else 'issue 8\'s goal: the bound moves ref at the fine limits and '
                'ignores the fine stroke (its stroke ratio on this pattern: '
                f'{bounds[d]["fine_only"]["max_fine_stroke_ratio"]:.1f}); with the stroke '
                'the coarse stage must carry the beam (chord rows of eq. 19: a period\'s '
                'ref may move at most d - delta_pos - w from the coarse chord)'))
    if (d, 'ours') in runs:
        r = runs[(d, 'ours')]
        t_o = r['metrics']['inspection_time_s']
        met = r['ok'] and t_o is not None and t_o <= GOAL_GRID_S
        goals.append(goal(f'{d}: ours <= {GOAL_GRID_S} s (every limit held, every target '
                          'reached)', f'{t_o} s', met,
                          '' if met else ('limits not met' if not r['ok'] else 'too slow')))
    for p in patterns:
        if (p, 'ours') not in runs or p not in TODAY_S:
            continue
        r = runs[(p, 'ours')]
        t_o, t_0 = r['metrics']['inspection_time_s'], TODAY_S[p]
        met = r['ok'] and t_o is not None and t_o <= (1.0 - GOAL_FASTER) * t_0
        goals.append(goal(f'{p}: ours >= {GOAL_FASTER:.0%} faster than issue 13\'s today '
                          f'({t_0} s)', '-' if t_o is None else
                          f'{1.0 - t_o / t_0:.1%} faster ({t_o:.3f} s)', met,
                          '' if met else ('limits not met' if not r['ok'] else 'too slow')))
    if (d, 'ours') in runs and runs[(d, 'ours')]['metrics']['inspection_time_s']:
        t_o = runs[(d, 'ours')]['metrics']['inspection_time_s']
        t_f = bounds[d]['fine_only']['inspection_time_s']
        goals.append(goal(f'{d}: the ratio to the fine-only bound reported',
                          f'{t_o / t_f:.2f}x ({t_o:.3f} s vs {t_f:.3f} s)',
                          runs[(d, 'ours')]['ok'], '' if runs[(d, 'ours')]['ok']
                          else 'the run did not meet its limits'))
    if timing is not None:
        ts = timing['ts_s']
        p99, mean = timing['governor_p99_s'], timing['mpc_mean_s']
        load = '/'.join(f'{v:.2f}' for v in timing['load_avg_1min'])
        met = p99 < GOAL_GOVERNOR_P99_TS * ts
        goals.append(goal(f'{timing["pattern"]}: governor p99 time per step < Ts/4 '
                          f'({GOAL_GOVERNOR_P99_TS * ts * 1e3:g} ms)', f'{p99 * 1e3:.3f} ms',
                          met, '' if met else f'load average {load} (2 shared cores)'))
        met = mean <= GOAL_MPC_MEAN_S
        goals.append(goal(f'{timing["pattern"]}: MPC OSQP mean per step (both axes) at '
                          f'N = {timing["mpc_n"]} <= {GOAL_MPC_MEAN_S * 1e3:g} ms',
                          f'{mean * 1e3:.3f} ms (p50 {timing["mpc_p50_s"] * 1e3:.3f} ms; CPU '
                          f'{timing["mpc_cpu_mean_s"] * 1e3:.3f} ms; '
                          f'{timing["mpc_iterations_per_axis"]:.1f} ADMM iterations per axis)',
                          met,
                          '' if met else f'load average {load} (2 shared cores)'))
    for p in patterns:
        if (p, 'optimized') not in runs or (p, 'ours') not in runs:
            continue
        r_o, r_g = runs[(p, 'optimized')], runs[(p, 'ours')]
        t_o, t_g = r_o['metrics']['inspection_time_s'], r_g['metrics']['inspection_time_s']
        if t_o is None or t_g is None:
            continue
        met = r_o['ok'] and t_o <= GOAL_OPTIMIZED_RATIO * t_g
        goals.append(goal(f'{p}.csv: visit_order optimized <= {GOAL_OPTIMIZED_RATIO}x given '
                          '(every limit held, every target reached)',
                          f'{t_o / t_g:.3f}x ({t_o:.3f} s vs {t_g:.3f} s)', met,
                          '' if met else ('limits not met' if not r_o['ok'] else
                                          'not short enough on this run')))
    for mach in ('ours', 'paper'):
        bad = [p for p in patterns if (p, mach) in runs and not runs[(p, mach)]['ok']]
        done = [p for p in patterns if (p, mach) in runs]
        if not done:
            continue
        why = ''
        if bad:
            why = '; '.join(
                f'{p}: {runs[(p, mach)]["metrics"]["points_reached"]}/'
                f'{runs[(p, mach)]["metrics"]["points_total"]} targets'
                + ('' if runs[(p, mach)]['end'] == 'finished' else f', {runs[(p, mach)]["end"]}')
                for p in bad)
            if mach == 'paper':
                why += (' (beam error above sim.target_tol_m at the arrival tick of zero-dwell '
                        'targets: Algorithm 1 restarts at full speed each step, and following '
                        'its acceleration steps exactly would take the fine stage past '
                        'a_max,f, so the acceleration-safe command gives up exactness there; '
                        'every plant ratio <= 1)')
        goals.append(goal(f'{mach}: no limit exceeded on any pattern (ratios <= 1, all '
                          f'targets reached)', f'{len(done) - len(bad)}/{len(done)} patterns',
                          not bad, why))
    data = {'runs': [{'pattern': p, 'machine': m, 'metrics': r['metrics'], 'end': r['end'],
                      'limits_met': r['ok'], 'wall_s': r['wall_s']}
                     for (p, m), r in runs.items()],
            'bounds': bounds, 'machines': MACHINES, 'wall_s': wall_s, 'workers': workers,
            'today_s': TODAY_S, 'timing': timing}
    return section('throughput', 'Throughput: ours against the paper and the bounds (issue 8)',
                   tables, goals, data)


def bench_section(quick: bool = False) -> dict:
    """Measure every pattern and machine (quick: the default pattern, ours and paper)."""
    patterns = (DEFAULT_PATTERN,) if quick else PATTERNS
    machines = ('ours', 'paper') if quick else tuple(MACHINES)
    runs, bounds, wall = measure(str(DEFAULT_PARAMS), patterns, machines, DEFAULT_WORKERS)
    timing = measure_timing(str(DEFAULT_PARAMS))
    return make_section(runs, bounds, patterns, machines, wall, DEFAULT_WORKERS, timing)


def main(argv: list[str] | None = None) -> int:
    """Run the measurements and print the tables; return 1 if a goal was not met."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--params', default=str(DEFAULT_PARAMS))
    p.add_argument('--quick', action='store_true', help='default pattern, ours and paper')
    p.add_argument('--workers', type=int, default=DEFAULT_WORKERS,
                   help='processes (2 cores here)')
    args = p.parse_args(argv)
    patterns = (DEFAULT_PATTERN,) if args.quick else PATTERNS
    machines = ('ours', 'paper') if args.quick else tuple(MACHINES)
    runs, bounds, wall = measure(args.params, patterns, machines, args.workers)
    timing = measure_timing(args.params)
    sec = make_section(runs, bounds, patterns, machines, wall, args.workers, timing)
    print_section(sec)
    return 0 if all_goals_met(sec) else 1


if __name__ == '__main__':
    sys.exit(main())
