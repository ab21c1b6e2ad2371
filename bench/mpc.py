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
bench_section(quick) (bench/run_all.py): the defaults; quick: N = 40, 200 stress steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
import sys
import time

import numpy as np

import bench_paths  # noqa: F401 - puts the sources on sys.path

from dualstage_common.horizon import CoarseHorizon  # noqa: E402
from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import load_pattern_csv  # noqa: E402
from dualstage_common.plant_config import PlantConfig, TimingConfig  # noqa: E402
from dualstage_governor.config import GovernorConfig  # noqa: E402
from dualstage_governor.governor import Governor, pattern_reach_m  # noqa: E402
from dualstage_mpc.config import MpcConfig  # noqa: E402
from dualstage_mpc.mpc import DualAxisMpc, MpcStatus  # noqa: E402
from mpc_reference import make_reference  # noqa: E402
from report_format import goal, print_section, section, table  # noqa: E402

PAPER_N = 40
PAPER_MEAN_S = 0.0047      # Sec. 5: mean computation time per step, N = 40, one i7 core
SOLVERS = ('osqp', 'pqp')
DEFAULT_HORIZONS = (10, 20, 40, 80)
from bench_paths import DEFAULT_PARAMS  # noqa: E402
from bench_paths import DEFAULT_PATTERN  # noqa: E402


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


def run_paired(plant: PlantConfig, x0: np.ndarray, horizons,
               solvers: tuple[str, ...] = SOLVERS, cfg: MpcConfig | None = None) -> dict:
    """
    Close the loop with OSQP, solve PQP on the same data; return per-solver records.

    solvers: the solvers timed ('osqp' first: its torques close the loop); cfg: the MPC
    settings (default: MpcConfig's), with the solver of each column.
    """
    cfg = cfg or MpcConfig()
    if solvers[0] != 'osqp':
        raise ValueError(f'the loop is closed with osqp: solvers must start with it, {solvers}')
    mpcs = {s: DualAxisMpc(plant.coarse, plant.timing, dataclasses.replace(cfg, solver=s))
            for s in solvers}
    a = [m.a for m in mpcs['osqp'].axes]
    b = [m.b for m in mpcs['osqp'].axes]
    rec = {s: {'t': [], 'cpu': [], 'it': [], 'status': []} for s in solvers}
    x = x0.copy()
    for horizon in horizons:
        applied = None
        for s in solvers:
            c0, t0 = time.thread_time(), time.perf_counter()
            res = mpcs[s].solve(x, horizon)
            rec[s]['t'].append(time.perf_counter() - t0)
            rec[s]['cpu'].append(time.thread_time() - c0)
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


COLUMNS = ('N', 'solver', 'steps', 'mean ms', 'p50 ms', 'p99 ms', 'max ms', 'mean/Ts',
           'p99/Ts', 'PQP/OSQP', 'iter/axis', 'capped', 'other', 'paper')
SCENARIOS = {'governor': 'governor ({pattern})',
             'stress': 'stress (ys_bar 4 mm off the feasible tube)'}


def measure(params: str | Path, pattern: str | Path, horizons: list[int],
            stress_steps: int) -> dict:
    """Run both scenarios for every N; return {scenario: [(N, solver, summary)]}."""
    flat = load_params_yaml(params)
    base = PlantConfig.from_params(flat)
    gcfg = GovernorConfig.from_params(flat)
    tables: dict[str, list[tuple[int, str, dict]]] = {'governor': [], 'stress': []}
    for n in horizons:
        print(f'mpc: N = {n}', file=sys.stderr, flush=True)
        plant = dataclasses.replace(base, timing=dataclasses.replace(base.timing, horizon_n=n))
        assert isinstance(plant.timing, TimingConfig)
        steps = list(governor_steps(plant, gcfg, Path(pattern)))
        first = steps[0]
        x0 = np.array([[first.ref_pos_m[0, 0], 0.0], [first.ref_pos_m[0, 1], 0.0]])
        rec = run_paired(plant, x0, (s.horizon for s in steps))
        tables['governor'] += [(n, s, summary(rec[s], plant.timing.ts_s)) for s in SOLVERS]
        x0, horizons_iter = stress_horizons(plant, stress_steps)
        rec = run_paired(plant, x0, horizons_iter)
        tables['stress'] += [(n, s, summary(rec[s], plant.timing.ts_s)) for s in SOLVERS]
    return tables


def table_rows(rows: list[tuple[int, str, dict]]) -> list[list]:
    """Return one scenario's rows: ms, fraction of Ts, ratio PQP/OSQP, the paper's figure."""
    means = {(n, s): st['mean'] for n, s, st in rows}
    out = []
    for n, s, st in rows:
        ratio = round(st['mean'] / means[(n, 'osqp')], 2) if s == 'pqp' else None
        paper = f'{PAPER_MEAN_S * 1e3:.1f} ms mean (PQP, i7 2.6 GHz)' if n == PAPER_N else ''
        ms = [round(st[q] * 1e3, 3) for q in ('mean', 'p50', 'p99', 'max')]
        out.append([n, s, int(st['steps']), *ms,
                    round(st['mean'] / st['ts'], 4), round(st['p99'] / st['ts'], 4), ratio,
                    round(st['it'], 1), int(st['capped']), int(st['other']), paper])
    return out


def goals_of(name: str, rows: list[tuple[int, str, dict]]) -> list[dict]:
    """Return the goals at N = 40 of one scenario (none if N = 40 was not run)."""
    st = {s: r for m, s, r in rows if m == PAPER_N}
    if len(st) < 2:
        return []
    osqp, pqp = st['osqp'], st['pqp']
    why = 'noisy shared machine: compare with the load average'
    return [
        goal(f'{name}, N = 40: OSQP mean <= 0.5 ms', f'{osqp["mean"] * 1e3:.3f} ms',
             osqp['mean'] <= 0.5e-3, why),
        goal(f'{name}, N = 40: OSQP p99 <= 2 ms', f'{osqp["p99"] * 1e3:.3f} ms',
             osqp['p99'] <= 2e-3, why),
        goal(f'{name}, N = 40: PQP mean <= 5x OSQP', f'{pqp["mean"] / osqp["mean"]:.2f}x',
             pqp['mean'] <= 5.0 * osqp['mean'], 'paired: both solvers on the same steps'),
    ]


def make_section(tables: dict, pattern: str | Path, load: tuple[float, float]) -> dict:
    """Return the bench section of measured tables."""
    notes = [f'load average (1 min) at start {load[0]:.2f}, at end {load[1]:.2f} (2 cores '
             'shared: timings are noisy)',
             'capped = axis-steps that hit the iteration cap (shifted plan applied); other = '
             'axis-steps with any other status than SOLVED (none expected)']
    out_tables, goals, data = [], [], {'load_avg_1min': list(load)}
    for i, (name, rows) in enumerate(tables.items()):
        title = SCENARIOS[name].format(pattern=Path(pattern).name)
        out_tables.append(table(f'{title}: solve time per step, both axes together [ms]; '
                                '/Ts = fraction of Ts', COLUMNS, table_rows(rows),
                                notes if i == len(tables) - 1 else ()))
        goals += goals_of(name, rows)
        data[name] = [{'N': n, 'solver': s, **{k: (float(v) if not isinstance(v, int) else v)
                                               for k, v in st.items()}}
                      for n, s, st in rows]
    return section('mpc', 'MPC solve time (OSQP and PQP)', out_tables, goals, data)


def bench_section(quick: bool = False) -> dict:
    """Measure the default workload (quick: N = 40 only, 200 stress steps)."""
    horizons, stress = ([PAPER_N], 200) if quick else (list(DEFAULT_HORIZONS), 1000)
    load0 = os.getloadavg()[0]
    tables = measure(DEFAULT_PARAMS, DEFAULT_PATTERN, horizons, stress)
    return make_section(tables, DEFAULT_PATTERN, (load0, os.getloadavg()[0]))


def main(argv: list[str] | None = None) -> int:
    """Run both scenarios for every N and print the tables and the goal check."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--params', default=str(DEFAULT_PARAMS))
    parser.add_argument('--pattern', default=str(DEFAULT_PATTERN))
    parser.add_argument('--horizons', type=int, nargs='+', default=list(DEFAULT_HORIZONS))
    parser.add_argument('--stress-steps', type=int, default=1000)
    args = parser.parse_args(argv)
    load0 = os.getloadavg()[0]
    tables = measure(args.params, args.pattern, args.horizons, args.stress_steps)
    print_section(make_section(tables, args.pattern, (load0, os.getloadavg()[0])))
    return 0


if __name__ == '__main__':
    sys.exit(main())
