#!/usr/bin/env python3
"""
Time the governor core per coarse step (mean, p99, max, and as a fraction of Ts).

Runs Governor.step() until FINISHED on a pattern: a CSV (--pattern) or, by default, a
serpentine grid of rectangular cells (--cols x --rows, cells --dx by --dy). Parameters come
from a params YAML (--params, the `/**` section) or the built-in defaults. Prints one table;
the ref duration is the time at which ref reaches the last target. bench_section(quick)
(bench/run_all.py): the default grid with the built-in defaults; quick: a 3 x 2 grid.
"""

from __future__ import annotations

import argparse
from collections import Counter
import sys
import time

import bench_paths  # noqa: F401 - puts the sources on sys.path

import numpy as np  # noqa: E402

from dualstage_common.horizon import EventKind  # noqa: E402
from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import load_pattern_csv, Pattern  # noqa: E402
from dualstage_common.plant_config import PlantConfig  # noqa: E402
from dualstage_governor.config import GovernorConfig  # noqa: E402
from dualstage_governor.governor import Governor, pattern_reach_m  # noqa: E402
from report_format import goal, print_section, section, table  # noqa: E402

DEFAULT_COLS, DEFAULT_ROWS = 6, 5
DEFAULT_DX_M, DEFAULT_DY_M = 0.03, 0.01
DEFAULT_MAX_STEPS = 20000


def serpentine(cols: int, rows: int, dx_m: float, dy_m: float) -> Pattern:
    """Return a serpentine grid: rows of cols targets, every other row walked backwards."""
    pts = []
    for r in range(rows):
        cs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        pts += [(c * dx_m, r * dy_m) for c in cs]
    return Pattern.from_points(pts)


def run(plant: PlantConfig, cfg: GovernorConfig, pattern: Pattern, max_steps: int) -> dict:
    """Step the governor to FINISHED; return timings and what it did."""
    t0 = time.perf_counter()
    gov = Governor(plant, cfg, pattern)
    init_s = time.perf_counter() - t0
    times, statuses = [], Counter()
    last_reached_s, peak_speed = None, 0.0
    while gov.k < max_steps:
        t = time.perf_counter()
        step = gov.step()
        times.append(time.perf_counter() - t)
        statuses[step.status.name] += 1
        peak_speed = max(peak_speed, *(abs(h.terminal[1]) for h in step.horizon))
        for e in step.events:
            if e.kind == EventKind.TARGET_REACHED and e.target_index == len(pattern) - 1:
                last_reached_s = (step.k + 1) * plant.timing.ts_s
        if step.finished or gov.stalled:
            break
    return {'times_s': np.array(times), 'init_s': init_s, 'statuses': statuses,
            'evaluations': gov.evaluations, 'last_reached_s': last_reached_s,
            'peak_speed_mps': peak_speed, 'finished': gov.finished}


COLUMNS = ('search', 'steps', 'mean ms', 'p99 ms', 'max ms', 'mean/Ts', 'p99/Ts', 'max/Ts',
           'evals/step', 'ref s', 'peak ys_bar m/s', 'statuses')


def measure(plant: PlantConfig, base: GovernorConfig, pattern: Pattern, what: str,
            searches: tuple[str, ...], max_steps: int) -> dict:
    """Run each speed search on the pattern; return the bench section."""
    ts_s = plant.timing.ts_s
    ts_ms = ts_s * 1e3
    rows, goals, data = [], [], {'pattern': what, 'targets': len(pattern), 'ts_s': ts_s,
                                 'horizon_n': plant.timing.horizon_n, 'nf': plant.timing.nf,
                                 'n_fir': base.n_fir, 'searches': {}}
    for search in searches:
        print(f'governor: speed search {search}', file=sys.stderr, flush=True)
        cfg = GovernorConfig(**{**base.__dict__, 'speed_search': search})
        r = run(plant, cfg, pattern, max_steps)
        t = r['times_s'] * 1e3
        mean, p99, mx = float(t.mean()), float(np.percentile(t, 99)), float(t.max())
        ref = round(r['last_reached_s'], 3) if r['last_reached_s'] is not None else None
        statuses = ', '.join(f'{k} {v}' for k, v in r['statuses'].items())
        rows.append([search, int(t.size), round(mean, 3), round(p99, 3), round(mx, 3),
                     round(mean / ts_ms, 4), round(p99 / ts_ms, 4), round(mx / ts_ms, 4),
                     round(r['evaluations'] / t.size, 2), ref, round(r['peak_speed_mps'], 4),
                     statuses + ('' if r['finished'] else ' (NOT FINISHED)')])
        goals += [goal(f'{search}: the governor finishes the pattern',
                       'finished' if r['finished'] else f'not finished after {t.size} steps',
                       r['finished']),
                  goal(f'{search}: p99 time per step < Ts ({ts_ms:g} ms)', f'{p99:.3f} ms',
                       p99 < ts_ms, 'a step must fit its coarse period')]
        data['searches'][search] = {
            'steps': int(t.size), 'mean_s': mean * 1e-3, 'p99_s': p99 * 1e-3,
            'max_s': mx * 1e-3, 'init_s': r['init_s'], 'evaluations': int(r['evaluations']),
            'last_reached_s': r['last_reached_s'], 'peak_speed_mps': r['peak_speed_mps'],
            'statuses': dict(r['statuses']), 'finished': bool(r['finished'])}
    note = (f'{what}, {len(pattern)} targets, Ts = {ts_ms:g} ms, N = {plant.timing.horizon_n}'
            f', Nf = {plant.timing.nf}, N_fir = {base.n_fir}; ref s = time at which ref '
            'reaches the last target')
    tab = table('Governor core: time per coarse step', COLUMNS, rows, [note])
    return section('governor', 'Governor time per step', [tab], goals, data)


def bench_section(quick: bool = False) -> dict:
    """Measure every speed search on the default 6 x 5 grid (quick: 3 x 2)."""
    plant, base = PlantConfig.from_params({}), GovernorConfig.from_params({})
    cols, rows = (3, 2) if quick else (DEFAULT_COLS, DEFAULT_ROWS)
    what = f'serpentine {cols} x {rows}, cells {DEFAULT_DX_M} m x {DEFAULT_DY_M} m'
    return measure(plant, base, serpentine(cols, rows, DEFAULT_DX_M, DEFAULT_DY_M), what,
                   ('lookahead', 'bisect', 'paper'), DEFAULT_MAX_STEPS)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, run each speed search and print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--params', help='ROS 2 params YAML (default: built-in defaults)')
    parser.add_argument('--pattern', help='pattern CSV x,y[,dwell_s] in m (default: grid)')
    parser.add_argument('--cols', type=int, default=DEFAULT_COLS)
    parser.add_argument('--rows', type=int, default=DEFAULT_ROWS)
    parser.add_argument('--dx', type=float, default=DEFAULT_DX_M, help='cell width [m]')
    parser.add_argument('--dy', type=float, default=DEFAULT_DY_M, help='cell height [m]')
    parser.add_argument('--search', choices=('lookahead', 'bisect', 'paper', 'all'),
                        default='all')
    parser.add_argument('--max-steps', type=int, default=DEFAULT_MAX_STEPS)
    args = parser.parse_args(argv)
    flat = load_params_yaml(args.params) if args.params else {}
    plant = PlantConfig.from_params(flat)
    base = GovernorConfig.from_params(flat)
    if args.pattern:
        pattern = load_pattern_csv(args.pattern, pattern_reach_m(plant, base))
        what = args.pattern
    else:
        pattern = serpentine(args.cols, args.rows, args.dx, args.dy)
        what = f'serpentine {args.cols} x {args.rows}, cells {args.dx} m x {args.dy} m'
    searches = ('lookahead', 'bisect', 'paper') if args.search == 'all' else (args.search,)
    print_section(measure(plant, base, pattern, what, searches, args.max_steps))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
