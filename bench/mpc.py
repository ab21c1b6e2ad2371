"""
Coarse MPC solve time per step, both axes together, OSQP and PQP, N = 10, 20, 40, 80.

Two scenarios, each one closed loop per N on the exact coarse plant:
- governor: the governor's reference for the pattern (default config/patterns/grid.csv), run
  until it finishes: the real workload (the output rows are rarely active);
- stress: a synthetic reference feasible by construction (tests/mpc_reference.py) whose
  target ys_bar is offset by up to 4 mm from the feasible tube, so output and terminal rows
  are active on many steps.
The plant follows the OSQP torques; PQP solves the same (x, horizon) at every step right
after OSQP, warm-started along the same trajectory: a paired comparison in one run, so a
change of machine load hits both columns alike. Time = wall time of DualAxisMpc.solve
(bounds, solver update and solve, plan check) for both axes; garbage collection stays on.
The machine is shared: compare columns of one run, not runs.

Usage: python3 bench/mpc.py [--params config/default.yaml] [--pattern PATH]
       [--horizons 10 20 40 80] [--stress-steps 1000]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for _path in ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'tests'):
    if str(ROOT / _path) not in sys.path:
        sys.path.insert(0, str(ROOT / _path))

from dualstage_common.horizon import CoarseHorizon  # noqa: E402
from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import load_pattern_csv  # noqa: E402
from dualstage_common.plant_config import PlantConfig, TimingConfig  # noqa: E402
from dualstage_governor.config import GovernorConfig  # noqa: E402
from dualstage_governor.governor import Governor, pattern_reach_m  # noqa: E402
from dualstage_mpc.config import MpcConfig  # noqa: E402
from dualstage_mpc.mpc import DualAxisMpc, MpcStatus  # noqa: E402
from mpc_reference import make_reference  # noqa: E402

PAPER_N = 40
PAPER_MEAN_S = 0.0047      # Sec. 5: mean computation time per step, N = 40, one i7 core
SOLVERS = ('osqp', 'pqp')


def governor_steps(plant: PlantConfig, gcfg: GovernorConfig, pattern_path: Path):
    """Yield the governor's CoarseStep until the pattern is finished."""
    pattern = load_pattern_csv(pattern_path, pattern_reach_m(plant, gcfg))
    gov = Governor(plant, gcfg, pattern)
    step = gov.step()
    yield step
    while not step.finished:
        step = gov.step()
        yield step


def stress_horizons(plant: PlantConfig, steps: int):
    """Yield (k, CoarseHorizon) of the synthetic stress reference, and the start state."""
    n = plant.timing.horizon_n
    refs = [make_reference(c, plant.timing.ts_s, steps + n + 2, 21 + i, ys_offset_m=0.004)
            for i, c in enumerate(plant.coarse)]
    x0 = np.array([r.x_true[0] + (0.002, -0.03) for r in refs])
    return x0, (CoarseHorizon(k, refs[0].horizon(k, n), refs[1].horizon(k, n))
                for k in range(steps))


def run_paired(plant: PlantConfig, x0: np.ndarray, horizons) -> dict:
    """Close the loop with OSQP, solve PQP on the same data; return per-solver records."""
    mpcs = {s: DualAxisMpc(plant.coarse, plant.timing, MpcConfig(solver=s)) for s in SOLVERS}
    a = [m.a for m in mpcs['osqp'].axes]
    b = [m.b for m in mpcs['osqp'].axes]
    rec = {s: {'t': [], 'it': [], 'status': []} for s in SOLVERS}
    x = x0.copy()
    for horizon in horizons:
        applied = None
        for s in SOLVERS:
            t0 = time.perf_counter()
            res = mpcs[s].solve(x, horizon)
            rec[s]['t'].append(time.perf_counter() - t0)
            rec[s]['it'].append(res.x.iterations + res.y.iterations)
            rec[s]['status'] += [int(res.x.status), int(res.y.status)]
            if s == 'osqp':
                applied = res
        for i in range(2):
            x[i] = a[i] @ x[i] + b[i] * applied[i].u_nm
    return rec


def summary(rec: dict, ts_s: float) -> dict:
    """Return the statistics of one solver's record."""
    t = np.asarray(rec['t'])
    status = np.bincount(rec['status'], minlength=len(MpcStatus))
    return {'steps': t.size, 'mean': t.mean(), 'p50': np.percentile(t, 50),
            'p99': np.percentile(t, 99), 'max': t.max(), 'ts': ts_s,
            'it': float(np.mean(rec['it'])) / 2.0,
            'capped': int(status[MpcStatus.MAX_ITER]),
            'other': int(status.sum() - status[MpcStatus.SOLVED] - status[MpcStatus.MAX_ITER])}


def print_table(title: str, rows: list[tuple[int, str, dict]]) -> None:
    """Print one scenario's table: ms, fraction of Ts, ratio PQP/OSQP, the paper's figure."""
    print(f'\n{title}: solve time per step, both axes together [ms]; /Ts = fraction of Ts')
    head = (f'{"N":>3} {"solver":<6} {"steps":>5} {"mean":>7} {"p50":>7} {"p99":>7} '
            f'{"max":>7} {"mean/Ts":>8} {"p99/Ts":>7} {"PQP/OSQP":>8} {"iter/axis":>9} '
            f'{"capped":>6} {"other":>5}  paper')
    print(head)
    print('-' * len(head))
    means = {(n, s): st['mean'] for n, s, st in rows}
    for n, s, st in rows:
        ratio = f'{st["mean"] / means[(n, "osqp")]:8.2f}' if s == 'pqp' else f'{"":8}'
        paper = f'{PAPER_MEAN_S * 1e3:.1f} ms mean (PQP, i7 2.6 GHz)' if n == PAPER_N else ''
        print(f'{n:3d} {s:<6} {st["steps"]:5d} {st["mean"] * 1e3:7.3f} {st["p50"] * 1e3:7.3f} '
              f'{st["p99"] * 1e3:7.3f} {st["max"] * 1e3:7.3f} {st["mean"] / st["ts"]:8.4f} '
              f'{st["p99"] / st["ts"]:7.4f} {ratio} {st["it"]:9.1f} {int(st["capped"]):6d} '
              f'{int(st["other"]):5d}  {paper}')


def main(argv: list[str] | None = None) -> int:
    """Run both scenarios for every N and print the tables and the goal check."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--params', default=str(ROOT / 'config' / 'default.yaml'))
    parser.add_argument('--pattern', default=str(ROOT / 'config' / 'patterns' / 'grid.csv'))
    parser.add_argument('--horizons', type=int, nargs='+', default=[10, 20, 40, 80])
    parser.add_argument('--stress-steps', type=int, default=1000)
    args = parser.parse_args(argv)
    flat = load_params_yaml(args.params)
    base = PlantConfig.from_params(flat)
    gcfg = GovernorConfig.from_params(flat)
    load0 = os.getloadavg()
    print(f'load average at start: {load0[0]:.2f} (2 cores shared: timings are noisy)')
    tables = {'governor': [], 'stress': []}
    for n in args.horizons:
        plant = dataclasses.replace(base, timing=dataclasses.replace(base.timing, horizon_n=n))
        assert isinstance(plant.timing, TimingConfig)
        steps = list(governor_steps(plant, gcfg, Path(args.pattern)))
        first = steps[0]
        x0 = np.array([[first.ref_pos_m[0, 0], 0.0], [first.ref_pos_m[0, 1], 0.0]])
        rec = run_paired(plant, x0, (s.horizon for s in steps))
        tables['governor'] += [(n, s, summary(rec[s], plant.timing.ts_s)) for s in SOLVERS]
        x0, horizons = stress_horizons(plant, args.stress_steps)
        rec = run_paired(plant, x0, horizons)
        tables['stress'] += [(n, s, summary(rec[s], plant.timing.ts_s)) for s in SOLVERS]
    print_table(f'governor ({Path(args.pattern).name})', tables['governor'])
    print_table('stress (ys_bar 4 mm off the feasible tube)', tables['stress'])
    print(f'\nload average at end: {os.getloadavg()[0]:.2f}')
    print('capped = axis-steps that hit the iteration cap (shifted plan applied); other = '
          'axis-steps with any other status than SOLVED (none expected)')
    for name, rows in tables.items():
        st = {s: r for m, s, r in rows if m == PAPER_N}
        if len(st) < 2:
            continue
        ok_mean = st['osqp']['mean'] <= 0.5e-3
        ok_p99 = st['osqp']['p99'] <= 2e-3
        ok_ratio = st['pqp']['mean'] <= 5.0 * st['osqp']['mean']
        print(f'goal at N = 40, {name}: OSQP mean <= 0.5 ms: {"yes" if ok_mean else "NO"}, '
              f'OSQP p99 <= 2 ms: {"yes" if ok_p99 else "NO"}, '
              f'PQP mean <= 5x OSQP: {"yes" if ok_ratio else "NO"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
