"""
Randomized guarantee sweep (issue 16.8): pattern families on randomly scaled machines.

Each case draws a pattern family (FAMILIES, 5-150 points), a machine from config/default.yaml
with every coarse and fine limit (coarse u_max, stroke, v_max; fine stroke, v_max, a_max),
the inertia and the damping of each axis scaled by its own log-uniform factor in [0.3, 3],
and delta_pos, delta_vel inside their valid ranges. The pattern goes through a CSV file and
the scenario's loader, as a user's would; the run is the closed loop of `simulate`.

Outcomes: ok (finished, every plant-measured limit ratio <= 1, every target reached, no
infeasible MPC step), refused (simulate exits 2; the message must name a parameter key with
its axis, or the pattern file and row), and the failures: violation, missed, infeasible,
stalled, unfinished, unclear-refusal, crashed.

Goal (issue 16): among accepted cases 0 violations, 0 infeasible MPC steps, 0 missed targets,
0 stalls. Exit status 0 if the goal holds and every refusal is clear, 1 otherwise.

Usage: python bench/sweep.py [--cases 200] [--seed 1] [--json out.json] [--family NAME ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
from pathlib import Path
import re
import sys
import tempfile
import time
import traceback
from typing import Any, Callable
import warnings

import bench_paths  # noqa: F401  (sources on sys.path)

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from dualstage_common.params import load_params_yaml, ParamError  # noqa: E402
from dualstage_common.pattern import PatternError  # noqa: E402
from dualstage_sim.metrics import RATIO_KEYS  # noqa: E402

SCALE_LO, SCALE_HI = 0.3, 3.0       # [-] log-uniform factor of every scaled key
POINTS_LO, POINTS_HI = 5, 150       # [-] points per pattern
MAX_HALF_EXTENT_M = 0.08            # [m] patterns within +-80 mm (the default ones: +-105 mm)
AXES = ('x', 'y')
SCALED_KEYS = tuple(
    [f'coarse.{a}.{k}' for a in AXES for k in ('u_max_nm', 'stroke_m', 'v_max_mps',
                                                 'inertia_kg', 'damping_nspm')]
    + [f'fine.{a}.{k}' for a in AXES for k in ('stroke_m', 'v_max_mps', 'a_max_mps2')])
# A refusal is clear if it names a key with its axis (coarse.x.u_max_nm), a governor key, or
# the pattern file with its row/target.
CLEAR_REFUSAL = re.compile(r'(coarse|fine)\.[xy]\.\w+|governor\.\w+|timing\.\w+|'
                           r'(row|target) \d+')
OUTCOMES = ('ok', 'refused', 'violation', 'missed', 'infeasible', 'stalled', 'unfinished',
            'unclear-refusal', 'crashed')
FAILURES = OUTCOMES[2:]


# ------------------------------------------------------------------------------- patterns
# Each family returns points (n, 2) [m] and dwell (n,) [s] inside +-half_m per axis, given
# the fine stroke d_f [m] of the machine (the scale at which the dual-stage split matters).

def _serpentine(rng: np.random.Generator, n: int, half: float, d_f: float):
    cols = max(2, int(round(math.sqrt(n) * rng.uniform(0.6, 1.6))))
    rows = max(1, math.ceil(n / cols))
    dx = min(d_f * math.exp(rng.uniform(math.log(0.3), math.log(4.0))), 2 * half / cols)
    dy = min(d_f * math.exp(rng.uniform(math.log(0.3), math.log(4.0))), 2 * half / rows)
    pts = []
    for r in range(rows):
        cs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        pts += [(c * dx, r * dy) for c in cs]
    pts = np.array(pts[:n])
    return pts - pts.mean(axis=0), np.zeros(len(pts))


def _random(rng, n, half, d_f):
    box = min(half, d_f * rng.uniform(1.0, 10.0))
    return rng.uniform(-box, box, (n, 2)), np.zeros(n)


def _clustered(rng, n, half, d_f):
    k = int(rng.integers(2, 6))
    centres = rng.uniform(-min(half, 8 * d_f), min(half, 8 * d_f), (k, 2))
    which = np.sort(rng.integers(0, k, n))
    return centres[which] + rng.uniform(-0.5 * d_f, 0.5 * d_f, (n, 2)), np.zeros(n)


def _zigzag(rng, n, half, d_f):
    step = d_f * rng.uniform(0.05, 0.9)                # below the fine stroke
    advance = min(d_f * rng.uniform(0.02, 0.5), 2 * half / n)
    i = np.arange(n)
    pts = np.stack([np.where(i % 2 == 0, 0.0, step), i * advance], axis=1)
    return pts - pts.mean(axis=0), np.zeros(n)


def _revisits(rng, n, half, d_f):
    base = rng.uniform(-min(half, 4 * d_f), min(half, 4 * d_f), (max(2, n // 3), 2))
    idx = rng.integers(0, len(base), n)
    jitter = rng.choice([0.0, 1e-6, 1e-5, 1e-4], size=(n, 1)) * rng.uniform(-1, 1, (n, 2))
    return base[idx] + jitter, np.zeros(n)


def _dwell(rng, n, half, d_f):
    pts, _ = _random(rng, n, half, d_f)
    dwell = np.where(rng.uniform(size=n) < 0.5, rng.uniform(0.0, 0.05, n), 0.0)
    return pts, dwell


def _long_jumps(rng, n, half, d_f):
    n = min(n, 12)
    return rng.uniform(-0.9 * half, 0.9 * half, (n, 2)), np.zeros(n)


def _dense_line(rng, n, half, d_f):
    spacing = d_f * rng.uniform(0.02, 0.3)
    angle = rng.uniform(0, 2 * math.pi)
    length = min(2 * half, spacing * (n - 1))
    s = np.linspace(-0.5 * length, 0.5 * length, n)
    return np.stack([s * math.cos(angle), s * math.sin(angle)], axis=1), np.zeros(n)


FAMILIES: dict[str, Callable] = {
    'serpentine': _serpentine, 'random': _random, 'clustered': _clustered,
    'zigzag': _zigzag, 'revisits': _revisits, 'dwell': _dwell, 'long_jumps': _long_jumps,
    'dense_line': _dense_line}


# ------------------------------------------------------------------------------- machines

def scaled_params(rng: np.random.Generator, base: dict[str, Any]) -> dict[str, Any]:
    """Return base (flat params) with every SCALED_KEYS value and the terminal box drawn."""
    flat = dict(base)
    for key in SCALED_KEYS:
        flat[key] = float(base[key]) * math.exp(rng.uniform(math.log(SCALE_LO),
                                                            math.log(SCALE_HI)))
    # delta_pos in (0, d): d = fine stroke - a_bound Ts^2 / 8 (checked again by the project)
    ts = float(base.get('timing.ts_s', 0.025))
    d_room = []
    for a in AXES:
        bound = ((flat[f'coarse.{a}.gain_n_per_nm'] * flat[f'coarse.{a}.u_max_nm']
                  + flat[f'coarse.{a}.damping_nspm'] * flat[f'coarse.{a}.v_max_mps'])
                 / flat[f'coarse.{a}.inertia_kg'])
        d_room.append(flat[f'fine.{a}.stroke_m'] - bound * ts ** 2 / 8)
    flat['governor.delta_pos_m'] = max(1e-5, min(d_room)) * rng.uniform(0.1, 0.6)
    v_min = min(flat[f'coarse.{a}.v_max_mps'] for a in AXES)
    flat['governor.delta_vel_mps'] = v_min * math.exp(rng.uniform(math.log(0.01),
                                                                  math.log(0.2)))
    flat['sim.max_run_time_s'] = 600.0
    return flat


def _nested(flat: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        parts = key.split('.')
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return {'/**': {'ros__parameters': tree}}


# ------------------------------------------------------------------------------- one case

def run_case(family: str, seed: int, base: dict[str, Any], work: Path,
             points: tuple[int, int] = (POINTS_LO, POINTS_HI)) -> dict[str, Any]:
    """Draw and run one case; return its record (outcome, metrics, what was drawn)."""
    from dualstage_sim.closed_loop import default_governor, run
    from dualstage_sim.scenario import Scenario
    from dualstage_sim.simulate_cli import simulate_main
    rng = np.random.default_rng(seed)
    flat = scaled_params(rng, base)
    n = int(rng.integers(points[0], points[1] + 1))
    rec: dict[str, Any] = {'family': family, 'seed': seed, 'points': n,
                           'delta_pos_m': flat['governor.delta_pos_m'],
                           'delta_vel_mps': flat['governor.delta_vel_mps']}
    params_file = work / f'case{seed}.yaml'
    params_file.write_text(yaml.safe_dump(_nested(flat)))
    try:
        scenario = Scenario.from_params(flat, source=str(params_file))
        half = min(0.8 * min(scenario.reach_m), MAX_HALF_EXTENT_M)
        d_f = min(f.stroke_m for f in scenario.plant.fine)
    except ParamError:
        half, d_f = 0.05, 0.01     # refused below: the pattern only has to exist
        scenario = None
    pts, dwell = FAMILIES[family](rng, n, half, d_f)
    pattern_file = work / f'case{seed}.csv'
    rows = ['x,y,dwell_s'] + [f'{float(p[0])!r},{float(p[1])!r},{float(w)!r}'
                              for p, w in zip(pts, dwell)]
    pattern_file.write_text('\n'.join(rows) + '\n')
    rec['points'] = len(pts)
    try:
        if scenario is None:
            raise ParamError('refused at load')       # re-derived by simulate below
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            pattern = scenario.load_pattern(pattern_file)
        governor = default_governor(scenario, pattern)
    except (ParamError, PatternError):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), warnings.catch_warnings():
            warnings.simplefilter('ignore')
            status = simulate_main(['--params', str(params_file), '--pattern',
                                    str(pattern_file), '--out', str(work / 'out'),
                                    '--no-progress'])
        rec['message'] = err.getvalue().strip().splitlines()[-1] if err.getvalue() else ''
        clear = status == 2 and bool(CLEAR_REFUSAL.search(rec['message']))
        rec['outcome'] = 'refused' if clear else 'unclear-refusal'
        rec['exit'] = status
        return rec
    t0 = time.perf_counter()
    result = run(scenario, pattern, progress=False, reference=governor)
    rec['wall_s'] = time.perf_counter() - t0
    m = result.metrics
    rec['metrics'] = {k: m[k] for k in RATIO_KEYS + (
        'inspection_time_s', 'points_reached', 'points_total', 'mpc_infeasible_steps',
        'max_beam_error_m')}
    from dualstage_sim.arrivals import arrivals_of_trajectory
    traj = result.trajectory
    arrivals = arrivals_of_trajectory(traj)
    rec['metrics']['max_arrival_error_m'] = max(
        (float(np.hypot(*a.beam_error_m)) for a in arrivals), default=0.0)
    # the fine loop's part: the beam against ref at the arrival tick (ref itself is on the
    # target there when the governor could put the arrival on a tick, else within a band)
    beam = traj.coarse_pos_m + traj.fine_pos_m
    rec['metrics']['max_arrival_tracking_error_m'] = max(
        (float(np.hypot(*(traj.ref_pos_m[a.tick] - beam[a.tick]))) for a in arrivals),
        default=0.0)
    worst = max((m[k] if m[k] is not None else math.inf) for k in RATIO_KEYS)
    rec['worst_ratio'] = worst
    if worst > 1.0:
        rec['outcome'] = 'violation'
    elif m['mpc_infeasible_steps']:
        rec['outcome'] = 'infeasible'
    elif result.stalled:
        rec['outcome'] = 'stalled'
    elif not result.finished:
        rec['outcome'] = 'unfinished'
    elif m['points_reached'] != m['points_total'] or m['inspection_time_s'] is None:
        rec['outcome'] = 'missed'
    else:
        rec['outcome'] = 'ok'
    return rec


EXACT_ARRIVAL_M = 1e-9     # [m] an arrival this close is exact (plant vs model: ~1e-11 m)


def _worst_arrival_error_m(records: list[dict[str, Any]],
                           key: str = 'max_arrival_error_m') -> float:
    """Return the largest beam error at an arrival over the records that ran [m]."""
    return max((r['metrics'].get(key, 0.0) for r in records if 'metrics' in r), default=0.0)


def table(records: list[dict[str, Any]]) -> str:
    """Return the per-family outcome counts as a markdown table."""
    fams = sorted({r['family'] for r in records})
    cols = [o for o in OUTCOMES if any(r['outcome'] == o for r in records)] or ['ok']
    lines = ['| family | cases | ' + ' | '.join(cols) + ' | worst plant ratio | '
             'worst beam error at an arrival [m] | worst beam - ref there [m] |',
             '|---|---:|' + '---:|' * len(cols) + '---:|---:|---:|']
    for fam in fams + ['all']:
        rs = [r for r in records if fam in ('all', r['family'])]
        worst = max((r.get('worst_ratio', 0.0) for r in rs), default=0.0)
        arrival = _worst_arrival_error_m(rs)
        tracking = _worst_arrival_error_m(rs, 'max_arrival_tracking_error_m')
        lines.append(f'| {fam} | {len(rs)} | '
                     + ' | '.join(str(sum(r['outcome'] == o for r in rs)) for o in cols)
                     + f' | {worst:.3f} | {arrival:.2g} | {tracking:.2g} |')
    return '\n'.join(lines)


def sweep(cases: int, seed: int, params: str, fams: list[str] | None = None,
          progress: bool = True) -> tuple[list[dict[str, Any]], float]:
    """Run `cases` cases from seed on; return their records and the wall time [s]."""
    base = load_params_yaml(params)
    fams = fams or list(FAMILIES)
    records = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='dualstage-sweep-') as tmp:
        for c in range(cases):
            family, case_seed = fams[c % len(fams)], seed + c
            try:
                rec = run_case(family, case_seed, base, Path(tmp))
            except Exception:  # noqa: B902 - a crash is an outcome of the sweep
                rec = {'family': family, 'seed': case_seed, 'outcome': 'crashed',
                       'message': traceback.format_exc(limit=3)}
            records.append(rec)
            if rec['outcome'] in FAILURES:
                print(f'sweep: case {c} ({family}, seed {case_seed}): {rec["outcome"]}: '
                      f'{rec.get("message", rec.get("metrics"))}', file=sys.stderr)
            if progress and (c + 1) % 10 == 0:
                print(f'sweep: {c + 1}/{cases} cases, {time.perf_counter() - t0:.0f} s',
                      file=sys.stderr, flush=True)
    return records, time.perf_counter() - t0


def bench_section(quick: bool = False) -> dict:
    """Run the sweep (quick: 16 cases, else 200) as a bench/run_all.py section."""
    from report_format import goal, section
    cases = 16 if quick else 200
    records, wall = sweep(cases, 1, str(bench_paths.DEFAULT_PARAMS), progress=False)
    fams = sorted({r['family'] for r in records})
    rows = []
    for fam in fams + ['all']:
        rs = [r for r in records if fam in ('all', r['family'])]
        rows.append([fam, len(rs)] + [sum(r['outcome'] == o for r in rs) for o in OUTCOMES]
                    + [round(max((r.get('worst_ratio', 0.0) for r in rs), default=0.0), 3),
                       float(f"{_worst_arrival_error_m(rs):.2g}"),
                       float(f"{_worst_arrival_error_m(rs, 'max_arrival_tracking_error_m'):.2g}")])
    accepted = [r for r in records if r['outcome'] != 'refused']
    goals = []
    for outcome in FAILURES:
        n = sum(r['outcome'] == outcome for r in records)
        goals.append(goal(f'sweep: 0 {outcome} among {len(accepted)} accepted cases',
                          str(n), n == 0))
    ok = [r for r in records if r['outcome'] == 'ok']
    key = 'max_arrival_tracking_error_m'
    inexact = sum(_worst_arrival_error_m([r], key) > EXACT_ARRIVAL_M for r in ok)
    goals.append(goal(f'sweep: the beam exactly on ref at every arrival of the {len(ok)} ok '
                      f'cases (<= {EXACT_ARRIVAL_M:g} m; dualstage_fine.arrival_plan)',
                      f'{inexact} case(s) not', inexact == 0))
    n = len(records)
    tab = {'title': f'Guarantee sweep: {n} cases (seeds 1..{n}), {wall:.0f} s wall',
           'columns': ['family', 'cases'] + list(OUTCOMES) + [
               'worst plant ratio', 'worst beam error at an arrival [m]',
               'worst beam - ref at an arrival [m]'],
           'rows': rows,
           'notes': ['machines: every coarse/fine limit, inertia and damping x log-uniform '
                     '[0.3, 3]; delta_pos, delta_vel drawn; refused = exit 2 naming the key '
                     'and axis (or file and row); missed, violated, infeasible, stalled: a '
                     'case the graph refuses at load (sim.preflight predicts this same run)',
                     'beam error at an arrival: target - beam at the arrival tick (10 um '
                     'tolerance); beam - ref: the fine loop\'s part (ref rests on the target '
                     'there, or within a_ref Tf^2 / 2 of it where the governor could not put '
                     'the arrival on a tick)']}
    return section('sweep', 'Guarantee sweep (issue 16)', [tab], goals,
                   {'records': records, 'wall_s': wall})


def main(argv: list[str] | None = None) -> int:
    """Run the sweep; print the table and each failure; return the exit status."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument('--cases', type=int, default=200)
    p.add_argument('--seed', type=int, default=1, help='seed of the first case')
    p.add_argument('--params', default=str(bench_paths.DEFAULT_PARAMS))
    p.add_argument('--family', nargs='*', choices=sorted(FAMILIES), default=None)
    p.add_argument('--json', default=None, help='write every case record to this file')
    args = p.parse_args(argv)
    records, wall = sweep(args.cases, args.seed, args.params, args.family)
    print(table(records))
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=1, default=float) + '\n')
    failed = [r for r in records if r['outcome'] in FAILURES]
    print(f'\n{len(records)} cases, {sum(r["outcome"] == "ok" for r in records)} ok, '
          f'{sum(r["outcome"] == "refused" for r in records)} refused (exit 2, key named), '
          f'{len(failed)} failed; wall {wall:.0f} s')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
