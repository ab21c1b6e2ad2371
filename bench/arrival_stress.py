#!/usr/bin/env python3
"""
Arrival stress (issue 16.4): patterns that make the fine loop plan its arrivals, and what the
preflight says of them.

bench/sweep.py's families sit inside +-80 mm with up to 150 points: their cells are small,
the coarse stage is slow at the arrivals, and the fine loop's one-step inverse never clips
there (0 planned ticks in 31 accepted cases, seeds 5000-5059). The default grid is harder
(30 mm cells: 326 planned ticks): the coarse stage still moves at 0.25 m/s when ref comes to
rest. This bench draws patterns of that kind, on the default machine and on machines scaled
as the sweep scales them (sweep.scaled_params), and on the default machine with
`governor.speed_search: bisect` (its arrivals needed the planner's linear program on the
default grid), and runs each through
dualstage_sim.preflight.predict (the run the graph would close):
- rows: a serpentine of 3-8 rows of 4-10 targets, cells of 15-45 mm by 10-40 mm, rotated;
- wide_random: 10-40 targets uniform in a square of up to +-100 mm.
Per machine kind and family: the cases, those the governor refuses at load (exit 2, as in the
sweep), those the preflight refuses (a predicted miss or broken limit), the fine ticks planned
for arrivals, the ticks whose clip no plan avoided, the linear programs solved, and the worst
beam - ref at an arrival.

Usage: python3 bench/arrival_stress.py [--cases N] [--seed S]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import tempfile
import time
from typing import Any
import warnings

import bench_paths  # noqa: F401  (sources on sys.path)

import numpy as np  # noqa: E402

from dualstage_common.params import load_params_yaml, ParamError  # noqa: E402
from dualstage_common.pattern import PatternError  # noqa: E402
import sweep  # noqa: E402

FAMILIES = ('rows', 'wide_random')
MACHINES = ('default', 'default_bisect', 'scaled')
WIDE_HALF_M = 0.1          # [m] wide_random's largest half extent (the default grid: 0.105)


def _rows(rng: np.random.Generator, reach_m: float) -> np.ndarray:
    """Return a rotated serpentine with large cells, inside reach_m."""
    cols, rows = int(rng.integers(4, 11)), int(rng.integers(3, 9))
    dx, dy = rng.uniform(0.015, 0.045), rng.uniform(0.010, 0.040)
    scale = min(1.0, 0.9 * reach_m / math.hypot(0.5 * dx * (cols - 1), 0.5 * dy * (rows - 1)))
    pts = []
    for r in range(rows):
        xs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        pts += [((c - 0.5 * (cols - 1)) * dx * scale, (r - 0.5 * (rows - 1)) * dy * scale)
                for c in xs]
    a = rng.uniform(0.0, 2.0 * math.pi)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return np.asarray(pts) @ rot.T


def _wide_random(rng: np.random.Generator, reach_m: float) -> np.ndarray:
    """Return 10-40 targets uniform in a square inside reach_m / sqrt(2)."""
    half = min(WIDE_HALF_M, 0.9 * reach_m / math.sqrt(2.0)) * rng.uniform(0.5, 1.0)
    return rng.uniform(-half, half, size=(int(rng.integers(10, 41)), 2))


def run_case(machine: str, family: str, seed: int, base: dict[str, Any],
             work: Path) -> dict[str, Any]:
    """Draw one case and predict its run; return its record."""
    from dualstage_sim.preflight import predict
    from dualstage_sim.scenario import Scenario
    rng = np.random.default_rng(seed)
    flat = sweep.scaled_params(rng, base) if machine == 'scaled' else dict(base)
    if machine == 'default_bisect':
        flat['governor.speed_search'] = 'bisect'
    rec: dict[str, Any] = {'machine': machine, 'family': family, 'seed': seed}
    try:
        scenario = Scenario.from_params(flat, source=f'case {seed}')
        reach = min(scenario.reach_m)
        pts = _rows(rng, reach) if family == 'rows' else _wide_random(rng, reach)
        path = work / f'case{seed}.csv'
        path.write_text('x,y\n' + ''.join(f'{float(x)!r},{float(y)!r}\n' for x, y in pts))
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            pattern = scenario.load_pattern(path)
        # the governor's own checks at load refuse inside the prediction, as in bringup
        pre = predict(scenario, pattern, progress=False)
    except (ParamError, PatternError) as exc:
        rec.update(outcome='refused by the governor', message=str(exc).splitlines()[0])
        return rec
    rec.update(outcome='accepted' if pre.accepted else 'refused by the preflight',
               problems=list(pre.problems), points=len(pattern), **pre.arrival_plans,
               worst_arrival_error_m=max((math.hypot(*a.beam_error_m) for a in pre.arrivals),
                                         default=0.0),
               inspection_time_s=pre.inspection_time_s)
    return rec


def stress(cases: int, seed: int) -> tuple[list[dict[str, Any]], float]:
    """Run `cases` cases from `seed` (machine and family alternate); return records, wall."""
    base = load_params_yaml(bench_paths.DEFAULT_PARAMS)
    work = Path(tempfile.mkdtemp(prefix='arrival_stress_'))
    t0 = time.perf_counter()
    records = []
    for i in range(cases):
        machine = MACHINES[(i // len(FAMILIES)) % len(MACHINES)]
        family = FAMILIES[i % len(FAMILIES)]
        records.append(run_case(machine, family, seed + i, base, work))
        if (i + 1) % 5 == 0 or i + 1 == cases:
            print(f'arrival_stress: {i + 1}/{cases} cases, {time.perf_counter() - t0:.0f} s',
                  file=sys.stderr, flush=True)
    return records, time.perf_counter() - t0


def summary_rows(records: list[dict[str, Any]]) -> list[list[Any]]:
    """Return one row per machine kind and family (then all): the counts of COLUMNS."""
    rows = []
    for m, f in [(m, f) for m in MACHINES for f in FAMILIES] + [('all', 'all')]:
        rs = [r for r in records if m in ('all', r['machine']) and f in ('all', r['family'])]
        ran = [r for r in rs if r['outcome'] != 'refused by the governor']
        rows.append([m, f, len(rs), len(rs) - len(ran),
                     sum(r['outcome'] == 'accepted' for r in ran),
                     sum(r['outcome'] == 'refused by the preflight' for r in ran),
                     sum(r.get('planned', 0) for r in ran),
                     sum(r.get('unplannable', 0) for r in ran),
                     sum(r.get('lp_solved', 0) for r in ran),
                     float(f"{max((r['worst_arrival_error_m'] for r in ran), default=0.0):.2g}")])
    return rows


COLUMNS = ['machine', 'family', 'cases', 'refused by the governor', 'accepted',
           'refused by the preflight', 'ticks planned', 'ticks unplannable', 'LPs',
           'worst arrival error [m]']


def table(records: list[dict[str, Any]]) -> str:
    """Return the Markdown table of summary_rows."""
    lines = ['| ' + ' | '.join(COLUMNS) + ' |', '|---|---|' + '---:|' * (len(COLUMNS) - 2)]
    lines += ['| ' + ' | '.join(f'{v:.2g}' if isinstance(v, float) else str(v) for v in row)
              + ' |' for row in summary_rows(records)]
    return '\n'.join(lines)


def bench_section(quick: bool = False) -> dict:
    """Run the stress cases (quick: 6, else 90) as a bench/run_all.py section."""
    from report_format import goal, section
    cases = 6 if quick else 90
    records, wall = stress(cases, 1)
    rows = summary_rows(records)
    ran = [r for r in records if r['outcome'] != 'refused by the governor']
    refused = sum(r['outcome'] == 'refused by the preflight' for r in ran)
    unplannable = sum(r.get('unplannable', 0) for r in ran)
    goals = [goal(f'arrival stress: 0 of the {len(ran)} cases the governor accepts refused by '
                  'the preflight (a predicted miss or broken limit)', str(refused),
                  refused == 0),
             goal('arrival stress: 0 arrival ticks whose clip no plan avoided',
                  str(unplannable), unplannable == 0)]
    tab = {'title': f'Arrival stress: {len(records)} cases (seeds 1..{len(records)}), '
                    f'{wall:.0f} s wall',
           'columns': COLUMNS,
           'rows': rows,
           'notes': ['rows: serpentines of 15-45 mm by 10-40 mm cells (the default grid: 30 '
                     'mm); wide_random: 10-40 targets within +-100 mm; scaled: '
                     'sweep.scaled_params; default_bisect: governor.speed_search bisect',
                     'arrival error: target - beam at the arrival tick (10 um tolerance)']}
    return section('arrival_stress', 'Arrival stress (issue 16.4)', [tab], goals,
                   {'records': records, 'wall_s': wall})


def main(argv: list[str] | None = None) -> int:
    """Run the stress cases, print the table and every preflight refusal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--cases', type=int, default=40)
    parser.add_argument('--seed', type=int, default=1)
    args = parser.parse_args(argv)
    records, wall = stress(args.cases, args.seed)
    print(table(records))
    for r in records:
        if r['outcome'] == 'refused by the preflight':
            print(f'seed {r["seed"]} ({r["machine"]}, {r["family"]}): {r["problems"]}')
    print(f'\n{len(records)} cases, wall {wall:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
