"""
Realtime mode at 1/Tf = 1 kHz: deadline misses, tick period, CPU per process, tracking.

Each configuration is one `bringup --mode realtime` run of the default scenario (params
config/default.yaml, pattern grid.csv; quick: irregular.csv, one configuration) in a fresh
output folder, on a free ROS_DOMAIN_ID (--domain-id auto) on localhost. From the run's files:
- <run>/bag.ticks.json (the sim, dualstage_sim.tick_stats): wall period between ticks p50/p99/
  max, fine-command round trip (start of the tick that produced the state -> command at the
  sim; due within one Tf), fine and coarse deadline misses, sim overruns, load average;
- <run>/bag.cpu.json (bringup): user + system CPU seconds per process during the run (from the
  sim's start; the sim's own process from its tick report);
- metrics.json (report): beam error and the limit ratios (above 1: a violated limit).
The machine has 2 cores shared with other work: compare rows of one run, not runs, and read
the load average next to each row.

Usage: python3 bench/realtime.py [--quick] [--configs NAME ...] [--pattern PATH]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'default.yaml'
GRID = ROOT / 'config' / 'patterns' / 'grid.csv'
IRREGULAR = ROOT / 'config' / 'patterns' / 'irregular.csv'

# name -> (bringup options, what it is)
CONFIGS: dict[str, tuple[list[str], str]] = {
    'baseline': (['--executor', 'single'],
                 'a process per node, SingleThreadedExecutor (before issue 8)'),
    'events': ([], 'a process per node, EventsExecutor (bringup default)'),
    'split': (['--composed', 'split'],
              'governor+mpc and fine+sim processes, EventsExecutor'),
    'all': (['--composed', 'all'], 'governor, mpc, fine, sim in one process'),
    'split_tuned': (['--composed', 'split', '--clock-period-ticks', '25', '--nice', '-10'],
                    'split, /clock every 25 ticks, fine+sim at nice -10'),
    'split_rt': (['--composed', 'split', '--clock-period-ticks', '25', '--rt-priority', '20'],
                 'split, /clock every 25 ticks, SCHED_FIFO (fine+sim 20, governor+mpc 10)'),
    'all_rt': (['--composed', 'all', '--clock-period-ticks', '25', '--rt-priority', '20'],
               'all in one process, /clock every 25 ticks, SCHED_FIFO 20'),
    'procs_rt': (['--clock-period-ticks', '25', '--rt-priority', '20'],
                 'a process per node, /clock every 25 ticks, SCHED_FIFO (fine, sim 20; '
                 'governor, mpc 10)'),
}
DEFAULT_CONFIGS = ('baseline', 'events', 'all', 'split', 'split_tuned', 'all_rt', 'procs_rt',
                   'split_rt')
QUICK_CONFIGS = ('split_tuned',)
GOAL_FINE_PCT = 0.1
RATIO_KEYS = ('max_fine_stroke_ratio', 'max_coarse_torque_ratio', 'max_coarse_speed_ratio',
              'max_coarse_stroke_ratio', 'max_fine_speed_ratio', 'max_fine_accel_ratio')


def run_config(name: str, pattern: Path, out: Path, timeout_s: float = 300.0) -> dict[str, Any]:
    """Run one realtime bringup; return its timing, CPU and metrics (error text on failure)."""
    options, _ = CONFIGS[name]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    cmd = [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params', str(PARAMS),
           '--pattern', str(pattern), '--out', str(out), '--name', 'run', '--mode', 'realtime',
           '--timeout', str(timeout_s), '--domain-id', 'auto', *options]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s + 60)
    row: dict[str, Any] = {'config': name, 'options': options, 'exit': proc.returncode,
                           'wall_s': time.monotonic() - t0}
    try:
        folder = out / 'run'   # bringup's run folder (--name run)
        row['ticks'] = json.loads((folder / 'bag.ticks.json').read_text())
        row['cpu'] = json.loads((folder / 'bag.cpu.json').read_text())
        row['metrics'] = json.loads((folder / 'metrics.json').read_text())
    except (OSError, ValueError) as exc:
        row['error'] = f'{exc}; bringup exit {proc.returncode}: {proc.stderr[-400:]}'
    return row


def cpu_cells(row: dict[str, Any]) -> str:
    """Return 'process s, ...' of the CPU spent during the run."""
    procs = row['cpu']['processes']
    cells = []
    for name, info in procs.items():
        run = info.get('cpu_run_s')
        if run is None and name in ('sim', 'graph', 'fine_sim'):
            run = row['ticks'].get('cpu_run_s')
        cells.append(f'{name} {run:.1f}' if run is not None else f'{name} ?')
    return ', '.join(cells)


def table_row(row: dict[str, Any]) -> list:
    """Return the printed cells of one configuration."""
    if 'error' in row:
        return [row['config'], row['error'][:60]] + [None] * 11
    t, m = row['ticks'], row['metrics']
    period, trip = t['tick_period'], t['fine_round_trip']
    ratio = max(m.get(k, 0.0) for k in RATIO_KEYS)
    load = t.get('loadavg') or [None]
    return [row['config'], f"{t['deadline_misses_fine']} ({t['deadline_misses_fine_pct']:.2f} %)",
            f"{t['deadline_misses_coarse']} / {t['coarse_deadlines']}", t['overruns'],
            round(period['p50_ms'], 3), round(period['p99_ms'], 3), round(period['max_ms'], 2),
            round(trip['p50_ms'], 3) if trip['count'] else None,
            round(trip['p99_ms'], 2) if trip['count'] else None,
            cpu_cells(row), f"{m['max_beam_error_m']:.2e}", round(ratio, 3),
            round(load[0], 2) if load[0] is not None else None]


COLUMNS = ['config', 'fine misses', 'coarse misses', 'sim overruns', 'period p50 [ms]',
           'p99 [ms]', 'max [ms]', 'round trip p50 [ms]', 'p99 [ms]',
           'CPU in the run [s]', 'max beam error [m]', 'max limit ratio', 'load 1 min']


def bench_section(quick: bool = False, configs: tuple[str, ...] | None = None,
                  pattern: Path | None = None) -> dict:
    """Run the configurations and return the bench section (bench/run_all.py interface)."""
    configs = configs or (QUICK_CONFIGS if quick else DEFAULT_CONFIGS)
    pattern = pattern or (IRREGULAR if quick else GRID)
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_realtime_') as tmp:
        for index, name in enumerate(configs):
            print(f'realtime: {name} ({pattern.name}) ...', file=sys.stderr, flush=True)
            rows.append(run_config(name, pattern, Path(tmp) / f'{index}_{name}'))
    goals = []
    good = [r for r in rows if 'error' not in r]
    if good:
        best = min(good, key=lambda r: r['ticks']['deadline_misses_fine_pct'])
        t = best['ticks']
        goals = [
            {'goal': f'fine deadline misses <= {GOAL_FINE_PCT} % (best configuration)',
             'measured': f"{t['deadline_misses_fine_pct']:.2f} % ({best['config']})",
             'met': t['deadline_misses_fine_pct'] <= GOAL_FINE_PCT,
             'why': 'a fine command is due one Tf = 1 ms after its state'},
            {'goal': 'no MPC (coarse) deadline miss (best configuration)',
             'measured': f"{t['deadline_misses_coarse']} of {t['coarse_deadlines']}",
             'met': t['deadline_misses_coarse'] == 0,
             'why': 'the torque of step k is due by the end of its period Ts'},
        ]
    notes = [f'{name}: {CONFIGS[name][1]} (bringup {" ".join(CONFIGS[name][0]) or "defaults"})'
             for name in configs]
    notes.append(f'pattern {pattern.name}; 2 shared cores: the load average (1 min) is that '
                 'at the end of each run, other work included')
    return {'name': 'realtime', 'title': 'Realtime mode at 1 kHz (bringup --mode realtime)',
            'tables': [{'title': f'realtime bringup, {pattern.name}', 'columns': COLUMNS,
                        'rows': [table_row(r) for r in rows], 'notes': notes}],
            'goals': goals, 'data': {'runs': rows}}


def print_section(section: dict) -> None:
    """Print the tables and goals of a section."""
    for table in section['tables']:
        print(f"\n{table['title']}")
        print(' | '.join(table['columns']))
        for row in table['rows']:
            print(' | '.join('' if c is None else str(c) for c in row))
        for note in table['notes']:
            print(f'  - {note}')
    for goal in section['goals']:
        print(f"goal: {goal['goal']}: {goal['measured']} -> "
              f"{'met' if goal['met'] else 'NOT met'} ({goal['why']})")


def main(argv: list[str] | None = None) -> int:
    """Run the realtime configurations and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--configs', nargs='+', choices=sorted(CONFIGS), default=None)
    parser.add_argument('--pattern', type=Path, default=None)
    parser.add_argument('--json', type=Path, default=None, help='also write the section here')
    args = parser.parse_args(argv)
    print(f'load average at start: {os.getloadavg()[0]:.2f} (2 shared cores)')
    section = bench_section(args.quick, tuple(args.configs) if args.configs else None,
                            args.pattern)
    print_section(section)
    if args.json:
        args.json.write_text(json.dumps(section, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
