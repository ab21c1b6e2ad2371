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
"""

from __future__ import annotations

import argparse
import dataclasses
from multiprocessing import Pool
from pathlib import Path
import sys
import time

ROOT = Path(__file__).resolve().parent.parent
for _pkg in ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
             'dualstage_sim'):
    if str(ROOT / _pkg) not in sys.path:
        sys.path.insert(0, str(ROOT / _pkg))

from dualstage_sim.baselines import coarse_only_bound, fine_only_bound  # noqa: E402
from dualstage_sim.baselines import UngovernedReference  # noqa: E402
from dualstage_sim.closed_loop import run  # noqa: E402
from dualstage_sim.metrics import RATIO_KEYS  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402

DELTA_POS_M = (0.001, 0.002, 0.003, 0.004, 0.005)
DELTA_VEL_MPS = (0.025, 0.05, 0.075)
PAPER_TABLE1_S = {        # Table 1 of the paper, inspection time [s] (its own pattern)
    0.025: (15.65, 18.6, 20.025, 23.65, 26.025),
    0.05: (15.325, 17.95, 21.85, 24.85, 26.025),
    0.075: (24.775, 24.85, 27.375, 28.5, 32.975),
}


def limits_met(metrics: dict) -> bool:
    """Return True if every ratio is <= 1 and every target was reached."""
    return (all(metrics[k] is not None and metrics[k] <= 1.0 for k in RATIO_KEYS)
            and metrics['points_reached'] == metrics['points_total']
            and metrics['inspection_time_s'] is not None)


def _cell(args: tuple[str, str, float, float]) -> tuple[float, float, dict, bool, float, str]:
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
            end)


def _fmt(value: float | None, width: int = 7) -> str:
    return f'{value:{width}.3f}' if value is not None else f'{"-":>{width}}'


def main(argv: list[str] | None = None) -> int:
    """Run the sweep and the baselines, print the tables; return 1 on a violated limit."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--params', default=str(ROOT / 'config' / 'default.yaml'))
    p.add_argument('--pattern', default=str(ROOT / 'config' / 'patterns' / 'grid.csv'))
    p.add_argument('--workers', type=int, default=2, help='processes (2 cores here)')
    args = p.parse_args(argv)
    wall0 = time.perf_counter()
    jobs = [(args.params, args.pattern, dp, dv) for dv in DELTA_VEL_MPS for dp in DELTA_POS_M]
    if args.workers > 1:
        with Pool(args.workers) as pool:
            cells = pool.map(_cell, jobs, chunksize=1)
    else:
        cells = [_cell(j) for j in jobs]
    by_key = {(c[0], c[1]): c for c in cells}
    print('Table 1: inspection time [s], ours / paper (the paper used its own pattern and '
          'plant; compare trends)')
    print('delta_vel \\ delta_pos ' + ''.join(f'{dp:>17}' for dp in DELTA_POS_M))
    all_ok = True
    for dv in DELTA_VEL_MPS:
        row = f'{dv:<22}'
        for i, dp in enumerate(DELTA_POS_M):
            m, ok = by_key[(dp, dv)][2], by_key[(dp, dv)][3]
            all_ok &= ok
            row += f'  {_fmt(m["inspection_time_s"])} / {PAPER_TABLE1_S[dv][i]:6.3f}' + (
                '' if ok else '!')
        print(row)
    print('every cell met every limit: ' + ('yes' if all_ok else 'NO (! marks the cells)'))
    print('per cell (delta_vel, delta_pos): how the run ended, max fine stroke ratio, max '
          'beam error, points reached, slowdown / fallback / MPC infeasible steps')
    for dv in DELTA_VEL_MPS:
        for dp in DELTA_POS_M:
            m, end = by_key[(dp, dv)][2], by_key[(dp, dv)][5]
            print(f'  {dv:<6} {dp:<6} {end:<9} stroke {m["max_fine_stroke_ratio"]:.3f}  beam '
                  f'{m["max_beam_error_m"] * 1e6:6.1f} um  points {m["points_reached"]}/'
                  f'{m["points_total"]}  steps {m["slowdown_steps"]}/{m["fallback_steps"]}/'
                  f'{m["mpc_infeasible_steps"]}')
    sweep_wall = time.perf_counter() - wall0
    print(f'sweep: {len(cells)} runs, {sweep_wall:.1f} s wall with {args.workers} workers '
          f'({sum(c[4] for c in cells):.1f} s of run time)')

    scenario = Scenario.from_yaml(args.params)
    pattern = scenario.load_pattern(args.pattern)
    ours = by_key[(scenario.governor.delta_pos_m, scenario.governor.delta_vel_mps)][2] \
        if (scenario.governor.delta_pos_m, scenario.governor.delta_vel_mps) in by_key \
        else run(scenario, pattern, progress=False).metrics
    a = fine_only_bound(scenario.plant, pattern)
    b = coarse_only_bound(scenario.plant, pattern)
    print('table1: baseline (c), the loop without governor', file=sys.stderr, flush=True)
    c = run(scenario, pattern, progress=False,
            reference=UngovernedReference(scenario.plant, scenario.governor, pattern)).metrics
    print()
    print('Baselines (default scenario)          inspection [s]  max fine stroke ratio')
    rows = (('ours (governor + MPC + fine PID)', ours['inspection_time_s'],
             ours['max_fine_stroke_ratio']),
            ('(a) fine only, stroke ignored', a.inspection_time_s, a.max_fine_stroke_ratio),
            ('(b) coarse only, bang-bang', b.inspection_time_s, b.max_fine_stroke_ratio),
            ('(c) no governor (MPC w/o stroke rows)', c['inspection_time_s'],
             c['max_fine_stroke_ratio']))
    for name, t, r in rows:
        print(f'{name:<38}{_fmt(t, 10)}      {r:8.3f}')
    print(f'(c): points reached {c["points_reached"]}/{c["points_total"]}, MPC infeasible '
          f'steps {c["mpc_infeasible_steps"]}, max beam error {c["max_beam_error_m"]:.2e} m')
    return 0 if all_ok else 1


if __name__ == '__main__':
    sys.exit(main())
