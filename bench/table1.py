"""
Table 1 of the paper: inspection time against the terminal set size (delta_pos, delta_vel).

Runs the offline closed loop on the default scenario and pattern for every cell of
delta_pos in {0.001 ... 0.005} m x delta_vel in {0.025, 0.05, 0.075} m/s, prints our
inspection time beside the paper's, checks that every cell met every limit (every ratio
<= 1, every target reached) and prints the baselines: (a) fine-only lower bound, (b)
coarse-only single-stage bang-bang, (c) no governor (unslowed ref, FIR split, MPC without
the stroke rows). Exit status 1 if a governed cell violated a limit.

Usage: python3 bench/table1.py [--params config/default.yaml]
       [--pattern config/patterns/grid.csv] [--workers 2]
bench_section(quick) (bench/run_all.py): the defaults; quick: only the default cell (one
worker) and the baselines.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
import dataclasses
import multiprocessing
import sys
import time
from typing import Callable, Iterable

import bench_paths  # noqa: F401 - puts the sources on sys.path

from dualstage_common.horizon import EventKind  # noqa: E402
from dualstage_sim.baselines import coarse_only_bound, fine_only_bound  # noqa: E402
from dualstage_sim.baselines import UngovernedReference  # noqa: E402
from dualstage_sim.closed_loop import run  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from dualstage_sim.verdict import run_problems  # noqa: E402
from report_format import all_goals_met, goal, print_section, section, table  # noqa: E402

from bench_paths import DEFAULT_PARAMS  # noqa: E402
from bench_paths import DEFAULT_PATTERN  # noqa: E402
DEFAULT_WORKERS = 2
# Workers start clean: 'spawn' gives each a fresh interpreter, so nothing of the parent (the
# signal handlers that bringup, recorder and replay install, locks held at fork time) is
# inherited; with 'fork' a worker forked after such handlers could not be ended and the
# pool's exit hung. A worker that dies breaks the pool, which is reported, never waited on.
POOL_START_METHOD = 'spawn'

DELTA_POS_M = (0.001, 0.002, 0.003, 0.004, 0.005)
DELTA_VEL_MPS = (0.025, 0.05, 0.075)
PAPER_TABLE1_S = {        # Table 1 of the paper, inspection time [s] (its own pattern)
    0.025: (15.65, 18.6, 20.025, 23.65, 26.025),
    0.05: (15.325, 17.95, 21.85, 24.85, 26.025),
    0.075: (24.775, 24.85, 27.375, 28.5, 32.975),
}


# The governor's checks, as its SLOWDOWN / FALLBACK events name the first one that failed
# (dualstage_governor.governor._VIOLATION_TEXT): which limit binds in a cell.
BINDING_CHECKS = (('Prop. 1', 'reachability (Prop. 1)'), ('eq. 19', 'eq. 19'),
                  ('5a', '(5a)'))


def binding_checks(events) -> dict[str, int]:
    """Return {check: slowdown and fallback events whose first failed check it is}."""
    counts = {name: 0 for name, _ in BINDING_CHECKS}
    for e in events:
        if e.kind in (EventKind.SLOWDOWN, EventKind.FALLBACK):
            for name, text in BINDING_CHECKS:
                if text in e.cause:
                    counts[name] += 1
                    break
    return counts


def limits_met(metrics: dict) -> bool:
    """Return True if the run passed the project's verdict (dualstage_sim.verdict)."""
    return not run_problems(metrics)


def _cell(args: tuple[str, str, float, float]
          ) -> tuple[float, float, dict, bool, float, str, dict]:
    params, pattern_path, dp, dv = args
    base = Scenario.from_yaml(params)
    scenario = dataclasses.replace(base, governor=dataclasses.replace(
        base.governor, delta_pos_m=dp, delta_vel_mps=dv))
    pattern = scenario.load_pattern(pattern_path)
    t0 = time.perf_counter()
    result = run(scenario, pattern, progress=False)
    wall = time.perf_counter() - t0
    print(f'table1: delta_pos {dp} m, delta_vel {dv} m/s: '
          f'{result.metrics["inspection_time_s"]} s in {wall:.1f} s wall', file=sys.stderr,
          flush=True)
    end = 'finished' if result.finished else ('STALLED' if result.stalled else 'time cap')
    return (dp, dv, result.metrics, result.finished and limits_met(result.metrics), wall,
            end, binding_checks(result.events))


def _r3(value: float | None) -> float | None:
    return round(value, 3) if value is not None else None


def sweep(params: str, pattern: str, delta_pos: tuple[float, ...],
          delta_vel: tuple[float, ...], workers: int) -> tuple[dict, float]:
    """Run every (delta_pos, delta_vel) cell; return ({(dp, dv): cell}, wall time [s])."""
    wall0 = time.perf_counter()
    jobs = [(params, pattern, dp, dv) for dv in delta_vel for dp in delta_pos]
    cells = run_jobs(_cell, jobs, workers)
    return {(c[0], c[1]): c for c in cells}, time.perf_counter() - wall0


def run_jobs(function: Callable, jobs: Iterable, workers: int) -> list:
    """
    Return [function(job) for job in jobs], on `workers` clean worker processes if > 1.

    Raise RuntimeError if a worker died (the pool is broken): the caller reports a failure
    instead of waiting for results that never come.
    """
    jobs = list(jobs)
    if workers <= 1:
        return [function(job) for job in jobs]
    context = multiprocessing.get_context(POOL_START_METHOD)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    try:
        return list(pool.map(function, jobs))
    except BrokenProcessPool as exc:
        raise RuntimeError(f'a table1 worker died ({exc}); the sweep is incomplete') from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def baselines(params: str, pattern_path: str, by_key: dict) -> tuple[list, dict]:
    """Run the baselines on the default scenario; return (table rows, raw numbers)."""
    scenario = Scenario.from_yaml(params)
    pattern = scenario.load_pattern(pattern_path)
    key = (scenario.governor.delta_pos_m, scenario.governor.delta_vel_mps)
    ours = by_key[key][2] if key in by_key else run(scenario, pattern, progress=False).metrics
    a = fine_only_bound(scenario.plant, pattern)
    b = coarse_only_bound(scenario.plant, pattern)
    print('table1: baseline (c), the loop without governor', file=sys.stderr, flush=True)
    c = run(scenario, pattern, progress=False,
            reference=UngovernedReference(scenario.plant, scenario.governor, pattern)).metrics
    rows = [['ours (governor + MPC + fine PID)', ours['inspection_time_s'],
             ours['max_fine_stroke_ratio']],
            ['(a) fine only, stroke ignored', a.inspection_time_s, a.max_fine_stroke_ratio],
            ['(b) coarse only, bang-bang', b.inspection_time_s, b.max_fine_stroke_ratio],
            ['(c) no governor (MPC w/o stroke rows)', c['inspection_time_s'],
             c['max_fine_stroke_ratio']]]
    data = {'ours': ours, 'fine_only': {'inspection_time_s': a.inspection_time_s,
                                        'max_fine_stroke_ratio': a.max_fine_stroke_ratio},
            'coarse_only': {'inspection_time_s': b.inspection_time_s,
                            'max_fine_stroke_ratio': b.max_fine_stroke_ratio},
            'no_governor': c}
    return [[name, _r3(t), _r3(r)] for name, t, r in rows], data


def make_section(by_key: dict, sweep_wall_s: float, workers: int, base_rows: list,
                 base_data: dict) -> dict:
    """Return the bench section: Table 1, the per-cell details, the baselines, the goal."""
    dps = sorted({k[0] for k in by_key})
    dvs = sorted({k[1] for k in by_key})
    rows, bad = [], []
    for dv in dvs:
        row: list = [dv]
        for dp in dps:
            m, ok = by_key[(dp, dv)][2], by_key[(dp, dv)][3]
            if not ok:
                bad.append((dv, dp))
            t = m['inspection_time_s']
            paper = (f'{PAPER_TABLE1_S[dv][DELTA_POS_M.index(dp)]:.3f}'
                     if dv in PAPER_TABLE1_S and dp in DELTA_POS_M else '-')
            row.append(('-' if t is None else f'{t:.3f}') + f' / {paper}'
                       + ('' if ok else ' !'))
        rows.append(row)
    runs = sum(c[4] for c in by_key.values())
    t1 = table('Table 1: inspection time [s], ours / paper',
               ['delta_vel \\ delta_pos'] + [str(dp) for dp in dps], rows,
               ['the paper used its own pattern and plant; compare trends',
                '! marks a cell that violated a limit or did not finish',
                f'sweep: {len(by_key)} runs, {sweep_wall_s:.1f} s wall with {workers} workers '
                f'({runs:.1f} s of run time)'])
    detail = []
    for dv in dvs:
        for dp in dps:
            m, end = by_key[(dp, dv)][2], by_key[(dp, dv)][5]
            binding = by_key[(dp, dv)][6]
            detail.append([dv, dp, end, round(m['max_fine_stroke_ratio'], 3),
                           round(m['max_beam_error_m'] * 1e6, 1),
                           f'{m["points_reached"]}/{m["points_total"]}', m['slowdown_steps'],
                           m['fallback_steps'], m['mpc_infeasible_steps']]
                          + [binding[name] for name, _ in BINDING_CHECKS])
    t2 = table('Table 1 per cell', ['delta_vel', 'delta_pos', 'end', 'max fine stroke ratio',
                                    'max beam error um', 'points', 'slowdown steps',
                                    'fallback steps', 'MPC infeasible steps']
               + [f'first failed: {name}' for name, _ in BINDING_CHECKS], detail,
               ['first failed: the governor\'s slowdown and fallback events by the first '
                'check that failed (its cause): the limit that binds in the cell (Prop. 1: '
                'reachability of the terminal boxes, eq. 19: the fine stroke, 5a: the boxes '
                'inside the coarse stroke and speed)'])
    c = base_data['no_governor']
    t3 = table('Baselines (default scenario)',
               ['', 'inspection [s]', 'max fine stroke ratio'], base_rows,
               [f'(c): points reached {c["points_reached"]}/{c["points_total"]}, MPC '
                f'infeasible steps {c["mpc_infeasible_steps"]}, max beam error '
                f'{c["max_beam_error_m"]:.2e} m'])
    n = len(by_key)
    goals = [goal('Table 1: every cell met every limit (ratios <= 1, every target reached)',
                  f'{n - len(bad)}/{n} cells' + (f'; failed (delta_vel, delta_pos): {bad}'
                                                 if bad else ''), not bad)]
    if len(dps) > 1:
        # as in the paper's Table 1 (every row rises): a larger terminal box in position costs
        # stroke room (eq. 19: d - delta_pos), so the time rises with delta_pos
        falls = []
        for dv in dvs:
            t = [by_key[(dp, dv)][2]['inspection_time_s'] for dp in dps]
            falls += [(dv, dps[i], dps[i + 1]) for i in range(len(t) - 1)
                      if t[i] is None or t[i + 1] is None or t[i + 1] < t[i]]
        steps = len(dvs) * (len(dps) - 1)
        goals.append(goal('Table 1: the inspection time rises with delta_pos in every row, as '
                          'in the paper', f'{steps - len(falls)}/{steps} steps of delta_pos '
                          'rise or stay', not falls,
                          '' if not falls else 'falls (delta_vel, from, to delta_pos): '
                          + ', '.join(map(str, falls))))
    data = {'cells': [{'delta_pos_m': dp, 'delta_vel_mps': dv, 'end': c[5], 'ok': c[3],
                       'wall_s': c[4], 'metrics': c[2], 'binding': c[6]}
                      for (dp, dv), c in sorted(by_key.items())],
            'sweep_wall_s': sweep_wall_s, 'workers': workers, 'baselines': base_data}
    return section('table1', 'Table 1: inspection time against the terminal set size',
                   [t1, t2, t3], goals, data)


def bench_section(quick: bool = False) -> dict:
    """Run the full sweep and the baselines (quick: only the default cell, one worker)."""
    params, pattern = str(DEFAULT_PARAMS), str(DEFAULT_PATTERN)
    if quick:
        gov = Scenario.from_yaml(params).governor
        dps, dvs, workers = (gov.delta_pos_m,), (gov.delta_vel_mps,), 1
    else:
        dps, dvs, workers = DELTA_POS_M, DELTA_VEL_MPS, DEFAULT_WORKERS
    by_key, wall = sweep(params, pattern, dps, dvs, workers)
    base_rows, base_data = baselines(params, pattern, by_key)
    return make_section(by_key, wall, workers, base_rows, base_data)


def main(argv: list[str] | None = None) -> int:
    """Run the sweep and the baselines, print the tables; return 1 on a violated limit."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--params', default=str(DEFAULT_PARAMS))
    p.add_argument('--pattern', default=str(DEFAULT_PATTERN))
    p.add_argument('--workers', type=int, default=DEFAULT_WORKERS,
                   help='processes (2 cores here)')
    args = p.parse_args(argv)
    by_key, wall = sweep(args.params, args.pattern, DELTA_POS_M, DELTA_VEL_MPS, args.workers)
    base_rows, base_data = baselines(args.params, args.pattern, by_key)
    sec = make_section(by_key, wall, args.workers, base_rows, base_data)
    print_section(sec)
    return 0 if all_goals_met(sec) else 1


if __name__ == '__main__':
    sys.exit(main())
