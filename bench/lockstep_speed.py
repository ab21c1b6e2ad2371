"""
Lockstep speed: simulated seconds per wall second of one run, three ways.

- simulate: the offline closed loop (dualstage_sim.closed_loop.run), in this process;
- in-process graph: governor, mpc, fine and sim nodes (plus the harness's probe) in one rclpy
  executor (tests/graph_harness.py), once with the SingleThreadedExecutor and once with
  rclpy's EventsExecutor; wall = from the sim's first state to its last (startup, i.e.
  node creation and matching, is reported apart);
- multi-process graph: `ros2run dualstage_bringup bringup --no-report` (five processes, DDS);
  wall = between the sim's "starting" and "run ... at tick" log lines; the rest of the
  bringup wall time (start of the processes, matching, stopping them) is reported apart.

Goals (issue 8): simulate >= 5x real time, the graphs >= 1x. Simulated time = ticks x Tf.
The DDS runs use ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a free ROS_DOMAIN_ID taken as
`bringup --domain-id auto` takes one (dualstage_bringup.domain: no bringup holds it, no test
run reserved it, no node is on it).

Usage: python3 bench/lockstep_speed.py [--params config/default.yaml]
       [--pattern config/patterns/grid.csv] [--quick] [--skip-multi-process]
bench_section(quick) (bench/run_all.py): every row on the default scenario; quick:
simulate and the in-process graph (SingleThreadedExecutor) on a 3-target pattern.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Any, Iterator

from bench_paths import ROOT  # puts the sources on sys.path

from report_format import goal, print_section, section, table  # noqa: E402

from bench_paths import DEFAULT_PARAMS  # noqa: E402
from bench_paths import DEFAULT_PATTERN  # noqa: E402
QUICK_TARGETS_M = ((0.0, 0.0), (0.01, 0.004), (0.02, -0.003))   # the quick 3-target pattern
GOAL_SIMULATE_X = 5.0
GOAL_GRAPH_X = 1.0
BRINGUP_TIMEOUT_S = 300.0
# ROS 2's default console format, set for the children so the sim's log lines parse
LOG_FORMAT = '[{severity}] [{time}] [{name}]: {message}'
START_RE = re.compile(r'\[(\d+\.\d+)\] \[sim\]: starting in')
END_RE = re.compile(r'\[(\d+\.\d+)\] \[sim\]: run (\S+) at tick (\d+)')
EXECUTORS = {'single': 'SingleThreadedExecutor', 'events': 'EventsExecutor'}


def say(text: str) -> None:
    """Print a progress line on stderr."""
    print(f'lockstep_speed: {text}', file=sys.stderr, flush=True)


@contextlib.contextmanager
def dds_environment() -> Iterator[int]:
    """Take a free localhost-only ROS domain and set it in os.environ for the duration."""
    from dualstage_bringup.domain import take_domain
    keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
    saved = {k: os.environ.get(k) for k in keys}
    lease = take_domain(None, dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    os.environ.update({'ROS_DOMAIN_ID': str(lease.domain_id),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    try:
        yield lease.domain_id
    finally:
        lease.release()
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def row(key: str, what: str, sim_s: float | None, wall_s: float | None,
        startup_s: float | None, status: str, note: str = '') -> dict:
    """Return one measurement: simulated and wall seconds, their ratio, how the run ended."""
    ratio = sim_s / wall_s if sim_s is not None and wall_s else None
    return {'key': key, 'what': what, 'sim_s': sim_s, 'wall_s': wall_s, 'x_real_time': ratio,
            'startup_s': startup_s, 'status': status, 'note': note}


def measure_simulate(params: Path, pattern: Path) -> dict:
    """Run the offline closed loop once; return its row."""
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    say(f'simulate, {pattern.name}')
    scenario = Scenario.from_yaml(params)
    pat = scenario.load_pattern(pattern)
    t0 = time.perf_counter()
    result = run(scenario, pat, progress=False)
    wall = time.perf_counter() - t0
    ticks = result.trajectory.ticks
    status = 'finished' if result.finished else ('stalled' if result.stalled else 'time cap')
    return row('simulate', 'simulate (offline closed loop, one process)',
               ticks * scenario.plant.timing.tf_s, wall, None, status,
               'wall = the run() call')


class _SimClock:
    """Record the wall time of the sim node's first and last state (wraps two methods)."""

    def __init__(self) -> None:
        self.start_s: float | None = None
        self.end_s: float | None = None

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        from dualstage_sim.sim_node import SimNode
        orig_start, orig_end = SimNode.try_start, SimNode.run_ended
        clock = self

        def try_start(node: Any) -> None:
            orig_start(node)
            if getattr(node, 'started', False) and clock.start_s is None:
                clock.start_s = time.perf_counter()

        def run_ended(node: Any) -> None:
            if clock.end_s is None:
                clock.end_s = time.perf_counter()
            orig_end(node)

        SimNode.try_start, SimNode.run_ended = try_start, run_ended
        try:
            yield
        finally:
            SimNode.try_start, SimNode.run_ended = orig_start, orig_end


def measure_in_process(params: Path, pattern: Path, executor_kind: str) -> dict:
    """Run the four nodes in one executor (rclpy initialised here); return its row."""
    import rclpy

    from dualstage_common.plant_config import PlantConfig
    from dualstage_common.params import load_params_yaml
    from graph_harness import run_graph_in_process
    say(f'in-process graph, {EXECUTORS[executor_kind]}, {pattern.name}')
    tf_s = PlantConfig.from_params(load_params_yaml(params)).timing.tf_s
    clock = _SimClock()
    t_call = time.perf_counter()
    with dds_environment():
        rclpy.init()
        try:
            with clock.installed():
                sim, _, harness_wall = run_graph_in_process(params, pattern,
                                                            executor_kind=executor_kind)
            status, ticks = sim.status, int(sim.plants.tick)
        finally:
            rclpy.try_shutdown()
    what = f'in-process graph, {EXECUTORS[executor_kind]}'
    if clock.start_s is not None and clock.end_s is not None:
        return row(f'graph_{executor_kind}', what, ticks * tf_s, clock.end_s - clock.start_s,
                   clock.start_s - t_call, status, 'wall = first to last state of the sim; '
                   'startup = node creation and matching')
    return row(f'graph_{executor_kind}', what, ticks * tf_s, harness_wall, None, status,
               'wall = the harness spin loop (sim start and end not seen)')


def parse_sim_log(text: str) -> tuple[float, float, str, int] | None:
    """Return (start stamp, end stamp [s], end status, ticks) from the sim's log, or None."""
    start = START_RE.search(text)
    end = END_RE.search(text)
    if not start or not end:
        return None
    return float(start.group(1)), float(end.group(1)), end.group(2), int(end.group(3))


def measure_multi_process(params: Path, pattern: Path) -> dict:
    """Run `ros2run dualstage_bringup bringup --no-report` once; return its row."""
    from dualstage_common.plant_config import PlantConfig
    from dualstage_common.params import load_params_yaml
    ros2run = shutil.which('ros2run')
    if ros2run is None:
        raise RuntimeError('ros2run not on PATH: source env.sh (make bench does)')
    tf_s = PlantConfig.from_params(load_params_yaml(params)).timing.tf_s
    say(f'multi-process graph (bringup), {pattern.name}')
    with tempfile.TemporaryDirectory(prefix='dualstage-bench-') as out:
        env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
               'RCUTILS_CONSOLE_OUTPUT_FORMAT': LOG_FORMAT}
        argv = [ros2run, 'dualstage_bringup', 'bringup', '--params', str(params), '--pattern',
                str(pattern), '--out', out, '--no-report', '--timeout', str(BRINGUP_TIMEOUT_S),
                '--domain-id', 'auto']
        t0 = time.perf_counter()
        proc = subprocess.run(argv, env=env, cwd=ROOT, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=BRINGUP_TIMEOUT_S + 120)
        total = time.perf_counter() - t0
        log = Path(out) / 'latest' / 'logs' / 'sim.log'   # bringup's run folder
        parsed = parse_sim_log(log.read_text(errors='replace')) if log.is_file() else None
    what = 'multi-process graph (bringup, 5 processes)'
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
        raise RuntimeError(f'bringup exited {proc.returncode}: ' + ' | '.join(tail))
    if parsed is None:
        return row('multi_process', what, None, total, None, 'finished',
                   'sim log lines not found: whole bringup wall time, startup included')
    start, end, status, ticks = parsed
    run_wall = end - start
    return row('multi_process', what, ticks * tf_s, run_wall, total - run_wall, status,
               'wall = sim log "starting" to "run ... at tick"; startup = the rest of the '
               'bringup wall time (starting, matching, stopping 5 processes)')


def write_quick_pattern(folder: Path) -> Path:
    """Write the quick 3-target pattern CSV into folder; return its path."""
    path = folder / 'quick3.csv'
    path.write_text('x,y,dwell_s\n' + ''.join(f'{x},{y},0.0\n' for x, y in QUICK_TARGETS_M))
    return path


def measure(params: Path, pattern: Path, quick: bool, multi_process: bool = True) -> dict:
    """Measure the rows (quick: simulate and one in-process graph on 3 targets)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix='dualstage-bench-') as tmp:
        if quick:
            pattern = write_quick_pattern(Path(tmp))
        rows.append(measure_simulate(params, pattern))
        kinds = ('single',) if quick else ('single', 'events')
        for kind in kinds:
            rows.append(measure_in_process(params, pattern, kind))
        if multi_process and not quick:
            rows.append(measure_multi_process(params, pattern))
    return make_section(rows, params, pattern if not quick else None, quick)


def _r(value: float | None, digits: int) -> float | None:
    return round(value, digits) if value is not None else None


def make_section(rows: list[dict], params: Path, pattern: Path | None, quick: bool) -> dict:
    """Return the bench section: one table of the rows, a goal per row."""
    what = pattern.name if pattern is not None else 'quick 3-target pattern'
    cells = [[r['what'], _r(r['sim_s'], 3), _r(r['wall_s'], 2), _r(r['x_real_time'], 2),
              _r(r['startup_s'], 2), r['status']] for r in rows]
    notes = [r['what'] + ': ' + r['note'] for r in rows if r['note']]
    notes.append(f'load average (1/5 min) at end: {os.getloadavg()[0]:.2f} / '
                 f'{os.getloadavg()[1]:.2f} (2 cores shared: timings are noisy)')
    tab = table(f'Lockstep speed, {what} ({Path(params).name}): simulated s per wall s',
                ['run', 'simulated s', 'wall s', 'x real time', 'startup s', 'end'], cells,
                notes)
    offline_s = next((r['sim_s'] for r in rows if r['key'] == 'simulate'), None)
    goals = []
    for r in rows:
        want = GOAL_SIMULATE_X if r['key'] == 'simulate' else GOAL_GRAPH_X
        x = r['x_real_time']
        measured = f'{x:.2f}x' if x is not None else 'n/a'
        ok = x is not None and x >= want and r['status'] == 'finished'
        why = 'run did not finish' if r['status'] != 'finished' else (
            'quick: short pattern' if quick else '')
        if (offline_s is not None and r['sim_s'] is not None
                and abs(r['sim_s'] - offline_s) > 1e-9):
            # lockstep reproduces simulate: another length means another run
            tab['notes'].append(f'{r["what"]}: {r["sim_s"]:.3f} s simulated, simulate '
                                f'{offline_s:.3f} s: the graph did not reproduce the run')
            why = (why + '; ' if why else '') + 'simulated time differs from simulate'
        goals.append(goal(f'{r["what"].split(" (")[0]} >= {want:g}x real time', measured,
                          ok, why))
    return section('lockstep_speed', 'Lockstep speed (simulated s per wall s)', [tab], goals,
                   {'rows': rows, 'quick': quick, 'pattern': what})


def bench_section(quick: bool = False) -> dict:
    """Measure on the default scenario (quick: simulate + in-process graph, 3 targets)."""
    return measure(DEFAULT_PARAMS, DEFAULT_PATTERN, quick)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, measure and print the table."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    p.add_argument('--params', type=Path, default=DEFAULT_PARAMS)
    p.add_argument('--pattern', type=Path, default=DEFAULT_PATTERN)
    p.add_argument('--quick', action='store_true',
                   help='simulate and the in-process graph on a 3-target pattern')
    p.add_argument('--skip-multi-process', action='store_true', help='no bringup run')
    args = p.parse_args(argv)
    print_section(measure(args.params.resolve(), args.pattern.resolve(), args.quick,
                          not args.skip_multi_process))
    return 0


if __name__ == '__main__':
    sys.exit(main())
