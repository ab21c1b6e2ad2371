#!/usr/bin/env python3
"""
Time the governor core per coarse step (mean, p99, max, and as a fraction of Ts).

Runs Governor.step() until FINISHED on a pattern: a CSV (--pattern) or, by default, a
serpentine grid of rectangular cells (--cols x --rows, cells --dx by --dy). Parameters come
from a params YAML (--params, the `/**` section) or the built-in defaults. Prints one table;
the ref duration is the time at which ref reaches the last target.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
import sys
import time

ROOT = Path(__file__).resolve().parent.parent
for pkg in ('dualstage_common', 'dualstage_governor', 'dualstage_mpc'):
    if str(ROOT / pkg) not in sys.path:
        sys.path.insert(0, str(ROOT / pkg))

import numpy as np  # noqa: E402

from dualstage_common.horizon import EventKind  # noqa: E402
from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import load_pattern_csv, Pattern  # noqa: E402
from dualstage_common.plant_config import PlantConfig  # noqa: E402
from dualstage_governor.config import GovernorConfig  # noqa: E402
from dualstage_governor.governor import Governor, pattern_reach_m  # noqa: E402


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


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, run each speed search and print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--params', help='ROS 2 params YAML (default: built-in defaults)')
    parser.add_argument('--pattern', help='pattern CSV x,y[,dwell_s] in m (default: grid)')
    parser.add_argument('--cols', type=int, default=6)
    parser.add_argument('--rows', type=int, default=5)
    parser.add_argument('--dx', type=float, default=0.03, help='cell width [m]')
    parser.add_argument('--dy', type=float, default=0.01, help='cell height [m]')
    parser.add_argument('--search', choices=('bisect', 'paper', 'both'), default='both')
    parser.add_argument('--max-steps', type=int, default=20000)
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
    ts_ms = plant.timing.ts_s * 1e3
    print(f'governor bench: {what}, {len(pattern)} targets, Ts = {ts_ms:g} ms, '
          f'N = {plant.timing.horizon_n}, Nf = {plant.timing.nf}, N_fir = {base.n_fir}')
    print(f'{"search":>7} {"steps":>6} {"mean ms":>8} {"p99 ms":>7} {"max ms":>7} '
          f'{"mean/Ts":>8} {"p99/Ts":>7} {"max/Ts":>7} {"evals/step":>10} {"ref s":>7} '
          f'{"peak ys_bar m/s":>15}  statuses')
    searches = ('bisect', 'paper') if args.search == 'both' else (args.search,)
    for search in searches:
        cfg = GovernorConfig(**{**base.__dict__, 'speed_search': search})
        r = run(plant, cfg, pattern, args.max_steps)
        t = r['times_s'] * 1e3
        mean, p99, mx = t.mean(), np.percentile(t, 99), t.max()
        ref = f'{r["last_reached_s"]:.3f}' if r['last_reached_s'] is not None else 'n/a'
        print(f'{search:>7} {t.size:>6} {mean:>8.3f} {p99:>7.3f} {mx:>7.3f} '
              f'{mean / ts_ms:>8.4f} {p99 / ts_ms:>7.4f} {mx / ts_ms:>7.4f} '
              f'{r["evaluations"] / t.size:>10.2f} {ref:>7} {r["peak_speed_mps"]:>15.4f}  '
              f'{dict(r["statuses"])}' + ('' if r['finished'] else '  (NOT FINISHED)'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
