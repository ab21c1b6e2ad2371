"""Bringup: start the graph (recorder, governor, mpc, fine, sim) as processes and summarise."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import sys
from typing import Callable, Dict, Optional, Sequence

from dualstage_bringup.domain import current_domain, DomainBusy, parse_domain, take_domain
from dualstage_bringup.supervisor import ChildCommand, GraphPlan, Interrupted, RunOutcome
from dualstage_bringup.supervisor import Supervisor, Timeouts
from dualstage_common import topics
from dualstage_common.cli import EXECUTOR_ENV, make_parser, parse_args, ros_param_arg
from dualstage_common.run_folder import new_run_folder, RunFolderError
from dualstage_common.run_scope import new_run_id

__all__ = ['ChildCommand', 'GraphPlan', 'Interrupted', 'RunOutcome', 'Supervisor', 'Timeouts',
           'graph_plan', 'main', 'supervise']

# (package, executable) started by bringup, in start order: the recorder first so that it
# sees every message, the sim last since it owns /clock and starts the run.
GRAPH = (
    ('dualstage_bag', 'recorder'),
    ('dualstage_governor', 'governor'),
    ('dualstage_mpc', 'mpc'),
    ('dualstage_fine', 'fine'),
    ('dualstage_sim', 'sim'),
)
# --composed: nodes sharing a process (dualstage_bringup graph), the recorder on its own.
COMPOSED_GRAPH = (('dualstage_bag', 'recorder'), ('dualstage_bringup', 'graph'))
COMPOSITIONS = ('none', 'all', 'split')
# Topics whose publishers (governor, mpc, fine) the recorder must have matched before the sim
# starts the run. /dualstage/state and /dualstage/arrivals come from the sim itself: its start
# gate publishes tick 0 only once the recorder is matched on both (sim_node.start_gate_missing;
# target 0 arrives at tick 0), so no topic of TOPIC_TYPES loses a message to discovery.
PRE_SIM_TOPICS = (topics.REF, topics.COARSE_REF, topics.EVENTS, topics.COARSE_CMD,
                  topics.FINE_CMD)

STATE_SUBSCRIBERS = 4  # governor, mpc, fine, recorder

EXECUTORS = ('events', 'single')

EXIT_OK = 0
EXIT_RUN_FAILED = 1      # the run did not finish, broke a limit, missed a target, a node failed
EXIT_USAGE = 2           # bad arguments, parameters, pattern, --out or missing executables
EXIT_REPORT_FAILED = 3   # the run completed and was recorded, but the report failed
EXIT_DOMAIN_BUSY = 4     # the ROS domain already holds a dualstage graph
EXIT_INTERRUPTED = 130   # Ctrl-C / SIGTERM: the stages braked, everything was stopped

# Inside the run folder OUT/<name>/ (dualstage_common.run_folder; OUT/latest points at it):
BAG_NAME = 'bag'                    # the recording: bag/bag_0.mcap + bag/metadata.yaml
TICKS_SUFFIX = '.ticks.json'        # the sim's realtime timing report, next to the bag
CPU_SUFFIX = '.cpu.json'            # CPU time per process, next to the bag
STATUS_FILE = 'recorder.status.json'  # the recorder's status (ready, matched, progress, end)
END_NOTE_FILE = 'end-note.json'     # why the run ended when the sim could not say it
RUN_FILE = 'run.json'               # run id, domain, outcome, verdict


def find_executable(package: str, executable: str) -> Path:
    """Return <prefix>/lib/<package>/<executable> as `ros2 run` finds it (ament index)."""
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise FileNotFoundError(f'package {package!r} not found in the ament index '
                                '(AMENT_PREFIX_PATH); source env.sh or the workspace') from None
    path = Path(prefix) / 'lib' / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise FileNotFoundError(f'no executable {executable!r} in {path.parent}')
    return path


def graph_plan(params: Path, pattern: Path, bag: Path, mode: str, *,
               run_id: str = '', tick_log: Optional[Path] = None, composed: str = 'none',
               nice: int = 0, rt_priority: int = 0, clock_period_ticks: Optional[int] = None,
               status_file: Optional[Path] = None, end_note: Optional[Path] = None,
               preflight_done: bool = False,
               find: Callable[[str, str], Path] = find_executable) -> GraphPlan:
    """
    Return the command lines of the five processes (see the README, bringup).

    run_id: every node gets `-p run_id:=...` and the recorder `--run-id`: they take only this
    run's messages (dualstage_common.run_scope).

    tick_log: where the sim writes its realtime timing report (dualstage_sim.tick_stats).
    composed: 'none' (a process per node), 'all' (governor, mpc, fine and sim in one
    process, dualstage_bringup graph) or 'split' (governor + mpc, then fine + sim).
    nice: niceness of the processes on the 1 kHz loop (sim and fine, or the composed graph).
    rt_priority: > 0 puts the same processes in SCHED_FIFO at that priority (once set up),
    the governor and mpc at rt_priority - 10 (at least 1).
    clock_period_ticks: overrides sim.clock_period_ticks (/clock every that many ticks).
    preflight_done: bringup predicted the run already (sim.preflight:=false for the sim).
    """
    # sim.mode goes to every node: the fine node computes only the newest state in realtime
    run_arg = ['-p', f'run_id:={run_id}'] if run_id else []
    common = ['--ros-args', '--params-file', str(params), '-p', 'use_sim_time:=true',
              '-p', f'sim.mode:={mode}', *run_arg]
    tick_arg = ['-p', ros_param_arg('tick_log_file', tick_log)] if tick_log else []
    if clock_period_ticks is not None:
        tick_arg += ['-p', f'sim.clock_period_ticks:={clock_period_ticks}']
    if preflight_done:
        tick_arg += ['-p', 'sim.preflight:=false']
    if composed not in COMPOSITIONS:
        raise ValueError(f'composed: one of {COMPOSITIONS}, got {composed!r}')
    exe = {name: str(find(pkg, name))
           for pkg, name in (GRAPH if composed == 'none' else COMPOSED_GRAPH)}
    # no use_sim_time: stamps come from the headers; no /clock subscription needed. bringup,
    # not the recorder, decides when the run is over (the sim's exit), so no --stop-on-finished
    recorder_argv = [exe['recorder'], '--out', str(bag), '--params', str(params),
                     '--pattern', str(pattern)] + (['--run-id', run_id] if run_id else [])
    if mode == 'lockstep':   # every tick has its commands: a gap in them is a lost message
        recorder_argv.append('--check-commands')
    if status_file is not None:
        recorder_argv += ['--status', str(status_file)]
    if end_note is not None:
        recorder_argv += ['--end-note', str(end_note)]
    recorder = ChildCommand('recorder', recorder_argv)
    files = {'status_file': status_file, 'end_note': end_note}
    if composed == 'all':
        # one process; graph_cli gives the sim use_sim_time false and waits for the
        # recorder's subscriptions itself, so the supervisor matches nothing first. The
        # governor shares the sim's process: Ctrl-C cannot stop it alone (no safe stop).
        return GraphPlan(recorder=recorder, nodes=[], match_topics=(), brake_first=None,
                         last=ChildCommand('graph', [exe['graph'], *common, '-p',
                                                     ros_param_arg('pattern_file', pattern), *tick_arg],
                                           nice=nice, rt_priority=rt_priority), **files)
    # the 40 Hz controllers below the 1 kHz loop but above the normal class: their commands
    # and the fine reference are due within a period, and under load a solve or a governor
    # step must not wait behind other work for that long
    slow_rt = max(rt_priority - 10, 1) if rt_priority > 0 else 0
    if composed == 'split':
        slow = ChildCommand('governor_mpc', [exe['graph'], '--nodes', 'governor,mpc', *common,
                                             '-p', ros_param_arg('pattern_file', pattern)],
                            rt_priority=slow_rt)
        fast = ChildCommand('fine_sim', [exe['graph'], '--nodes', 'fine,sim', *common,
                                         '-p', ros_param_arg('pattern_file', pattern), *tick_arg],
                            nice=nice, rt_priority=rt_priority)
        return GraphPlan(recorder=recorder, nodes=[slow], last=fast,
                         match_topics=(topics.REF, topics.COARSE_REF, topics.EVENTS,
                                       topics.COARSE_CMD), brake_first='governor_mpc', **files)
    return GraphPlan(
        recorder=recorder,
        nodes=[
            ChildCommand('governor', [exe['governor'], *common,
                                      '-p', ros_param_arg('pattern_file', pattern)], rt_priority=slow_rt),
            ChildCommand('mpc', [exe['mpc'], *common], rt_priority=slow_rt),
            ChildCommand('fine', [exe['fine'], *common], nice=nice, rt_priority=rt_priority),
        ],
        # the sim owns /clock: it runs on its own (steady/wall) time, not on /clock. It starts
        # tick 0 once every /dualstage/state subscriber of this graph is matched: governor,
        # mpc, fine and the recorder.
        last=ChildCommand('sim', [exe['sim'], '--ros-args', '--params-file', str(params),
                                  '-p', 'use_sim_time:=false', '-p', f'sim.mode:={mode}',
                                  *run_arg, '-p', ros_param_arg('pattern_file', pattern),
                                  '-p', f'sim.start_subscribers:={STATE_SUBSCRIBERS}',
                                  *tick_arg], nice=nice, rt_priority=rt_priority),
        match_topics=PRE_SIM_TOPICS, brake_first='governor', **files,
    )


def build_parser() -> argparse.ArgumentParser:
    """Return the bringup command line."""
    parser = make_parser('bringup', __doc__)
    parser.add_argument('--params', default='config/default.yaml',
                        help='ROS 2 params YAML for every node (default: %(default)s)')
    parser.add_argument('--pattern', default='config/patterns/grid.csv',
                        help='target pattern CSV (default: %(default)s)')
    parser.add_argument('--out', default='out/runs',
                        help='each run writes its own folder OUT/NAME (recording bag/, logs/, '
                        'metrics, plots); OUT/latest points at the newest (default: '
                        '%(default)s)')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='sim time mode (default: %(default)s)')
    parser.add_argument('--name', '--bag', dest='name', default=None, metavar='NAME',
                        help='name of the run folder inside --out (default: '
                        'run_YYYYmmdd-HHMMSS; an existing one is refused)')
    parser.add_argument('--domain-id', default=None, metavar='N|auto',
                        help='ROS_DOMAIN_ID of the run: N (0-101), or auto (a free one); a '
                        'domain that already holds a dualstage graph is refused (default: '
                        '$ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--timeout', type=float, default=600.0, metavar='S',
                        help='wall seconds from the sim start to the end of the run '
                        '(default: %(default)s)')
    parser.add_argument('--no-report', action='store_true',
                        help='record only; do not run the report')
    parser.add_argument('--no-plots', action='store_true',
                        help='report metrics.json only, no PNG (the verdict is the same)')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='rclpy executor of the nodes: events (rclpy.experimental '
                        'EventsExecutor, about 3x less CPU per message) or single '
                        '(SingleThreadedExecutor) (default: %(default)s)')
    parser.add_argument('--nice', type=int, default=0, metavar='N',
                        help='scheduling niceness of the processes on the 1 kHz loop (sim and '
                        'fine, or the --composed graph); negative needs CAP_SYS_NICE '
                        '(default: %(default)s)')
    parser.add_argument('--rt-priority', type=int, default=0, metavar='P',
                        help='> 0: the same processes as --nice switch every thread to '
                        'SCHED_FIFO at priority P once set up (1-99; Linux, needs '
                        'CAP_SYS_NICE; they sleep between ticks, and the kernel keeps 5 %% of '
                        'each core for the rest) (default: off)')
    parser.add_argument('--clock-period-ticks', type=int, default=None, metavar='N',
                        help='publish /clock every N fine ticks (overrides '
                        'sim.clock_period_ticks of --params)')
    parser.add_argument('--composed', choices=COMPOSITIONS, default='none',
                        help='nodes sharing a process and executor (dualstage_bringup graph, like '
                        'ROS 2 composition): none (a process per node), all (governor, mpc, '
                        'fine, sim in one), split (governor + mpc, and fine + sim: the 1 kHz '
                        'loop alone); the recorder always runs on its own (default: '
                        '%(default)s)')
    return parser


def _validate_inputs(params: Path, pattern: Path):
    """Return (error message or None, scenario, loaded pattern) for the params and pattern."""
    for path, what in ((params, '--params'), (pattern, '--pattern')):
        if not path.is_file():
            return f'{what}: no such file: {path}', None, None
    from dualstage_common.params import ParamError
    from dualstage_common.pattern import PatternError
    from dualstage_sim.scenario import Scenario
    try:
        scenario = Scenario.from_yaml(params)
        loaded = scenario.load_pattern(pattern)
    except (ParamError, PatternError) as exc:
        return str(exc), None, None
    return None, scenario, loaded


def _preflight(scenario, loaded, pattern: Path) -> Optional[str]:
    """
    Predict the run offline (dualstage_sim.preflight); return the refusal's text or None.

    loaded: the pattern as _validate_inputs read it from the file `pattern`. Before any process, folder or bag exists: a refused pattern leaves nothing behind. The
    sim node is then told not to predict the same run again (graph_plan's preflight_done).
    """
    from dualstage_sim.preflight import predict
    print(f'bringup: preflight: predicting the run of {pattern.name} offline', flush=True)
    try:   # the governor's coupled checks (terminal box, first target) refuse here first
        result = predict(scenario, loaded,
                         progress=lambda line: print(f'bringup: preflight: {line}',
                                                     flush=True))
    except ValueError as exc:     # ParamError, PatternError
        return str(exc)
    if not result.accepted:
        return result.refusal(str(pattern))
    print(f'bringup: {result.summary()}', flush=True)
    return None


def timeouts_for(scenario, run_s: float, mode: str) -> Timeouts:
    """
    Return the wall-clock limits of a run of `scenario`.

    brake_s: once the governor is stopped, the sim needs its watchdog (lockstep_timeout_s,
    realtime governor_watchdog_s) plus the safe stop (<= safe_stop_time_s of sim time, run
    here at no less than a tenth of real time) to end the run; 5 s on top for the start-up of
    a loaded machine.
    """
    if scenario is None:
        return Timeouts(run_s=run_s)
    sim = scenario.sim
    watchdog_s = sim.lockstep_timeout_s if mode == 'lockstep' else sim.governor_watchdog_s
    return Timeouts(run_s=run_s, brake_s=watchdog_s + 10.0 * sim.safe_stop_time_s + 5.0)


def run_report(bag: Path, out: Path, params: Path, pattern: Path, plots: bool = True) -> int:
    """
    Run the report (metrics JSON, plots) on the recording in this process; return its status.

    report_cli takes the recording as its positional argument; the params and pattern are
    passed explicitly (the recorder also stores them in the MCAP as attachments).
    """
    from dualstage_sim import report_cli
    argv = [str(bag), '--params', str(params), '--pattern', str(pattern), '--out', str(out)]
    if not plots:
        argv.append('--no-plots')
    try:
        status = report_cli.main(argv)
    except SystemExit as exc:
        status = exc.code
    except Exception as exc:  # noqa: BLE001 - the run is recorded; report the failure
        print(f'bringup: report failed: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    if status is None:
        return 0
    return status if isinstance(status, int) else 1


def _install_signal_handlers(supervisor_ref: Dict[str, Supervisor]) -> Dict[int, object]:
    def handler(signum, _frame):
        sup = supervisor_ref.get('sup')
        if sup is not None and sup.stopping:
            sup.hurry = True  # a signal while stopping: straight to SIGKILL
            return
        raise Interrupted(signal.Signals(signum).name)

    return {sig: signal.signal(sig, handler)
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}


def supervise(plan: GraphPlan, log_dir: Path, *, timeouts: Timeouts = Timeouts(),
              env: Optional[Dict[str, str]] = None) -> RunOutcome:
    """
    Run `plan` under a Supervisor with bringup's signal handling; return the outcome.

    SIGINT, SIGTERM or SIGHUP end the run: a moving run is first brought to rest (the
    governor stops, the sim's safe stop brakes both stages), then every child is stopped
    (SIGINT, SIGTERM, SIGKILL) and the outcome says interrupted; another signal during the
    stop goes straight to SIGKILL.
    """
    ref: Dict[str, Supervisor] = {}
    previous = _install_signal_handlers(ref)
    try:
        ref['sup'] = Supervisor(plan, Path(log_dir), timeouts=timeouts, env=env)
        return ref['sup'].run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def write_cpu_report(path: Path, outcome: RunOutcome, mode: str) -> None:
    """Print and write (JSON) the CPU time of every process of the run."""
    report = {'mode': mode, 'run_wall_s': outcome.run_wall_s, 'processes': outcome.cpu,
              'loadavg': list(os.getloadavg()) if hasattr(os, 'getloadavg') else None}
    cells = []
    for name, row in outcome.cpu.items():
        total, run = row.get('cpu_s'), row.get('cpu_run_s')
        cells.append(f'{name} {total:.1f}' if total is not None else f'{name} ?')
        if run is not None:
            cells[-1] += f' ({run:.1f} in the run)'
    print(f'bringup: CPU s per process: {", ".join(cells)}', flush=True)
    try:
        path.write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
    except OSError as exc:
        print(f'bringup: cannot write {path}: {exc}', file=sys.stderr)


def print_counts(counts_file: Path) -> Optional[dict]:
    """Print the recorder's per-topic counts; return them (None if missing)."""
    try:
        report = json.loads(counts_file.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        print(f'bringup: no recorder counts at {counts_file}', file=sys.stderr)
        return None
    rows = report.get('topics', {})
    foreign = any(row.get('foreign') for row in rows.values())   # another run's messages
    print(f'{"topic":<24} {"received":>9} {"written":>9}' + (f' {"foreign":>9}' if foreign
                                                             else ''))
    for topic, row in rows.items():
        print(f'{topic:<24} {row["received"]:>9} {row["written"]:>9}'
              + (f' {row.get("foreign", 0):>9}' if foreign else ''))
    return report


def reindex_if_cut(bag: Path) -> Optional[str]:
    """
    Make a bag whose recorder died (SIGKILL, disk full) readable by every reader (reindex).

    Return a line saying what was done, or None for a complete bag.
    """
    from dualstage_bag import bag_reader
    try:
        mcap = bag_reader.resolve_mcap(bag)
    except (OSError, ValueError):
        return None
    try:
        if bag_reader.bag_summary(mcap).complete:
            return None
        report = bag_reader.repair(mcap, keep_original=True)
    except (OSError, ValueError) as exc:
        return f'reindex of {mcap} failed: {exc}'
    return (f'the recording was cut (recorder gone); reindexed: {report.messages} messages '
            f'kept in {mcap}, the cut file kept as {mcap.name}.truncated')


def main(args: Sequence[str] | None = None) -> int:
    """Run the graph end to end; return the exit status (see the EXIT_* constants)."""
    options, ros_argv = parse_args(build_parser(), args)
    if len(ros_argv) > 1:
        print('bringup: --ros-args are not used (each node gets --params-file)',
              file=sys.stderr)
    params = Path(options.params).resolve()
    pattern = Path(options.pattern).resolve()
    error, scenario, loaded = _validate_inputs(params, pattern)
    requested: Optional[int] = None
    if error is None:
        try:  # None: auto
            requested = parse_domain(options.domain_id) if options.domain_id else \
                current_domain(os.environ)
        except ValueError as exc:
            error = str(exc) if options.domain_id else f'ROS_DOMAIN_ID: {exc}'
    if error is None:
        try:
            for pkg, exe in (GRAPH if options.composed == 'none' else COMPOSED_GRAPH):
                find_executable(pkg, exe)
        except FileNotFoundError as exc:
            error = str(exc)
    if error is None and scenario.sim.preflight:
        error = _preflight(scenario, loaded, pattern)
    if error is not None:
        print(f'bringup: error: {error}', file=sys.stderr)
        return EXIT_USAGE
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    env[EXECUTOR_ENV] = options.executor
    try:
        lease = take_domain(requested, env)
    except DomainBusy as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return EXIT_DOMAIN_BUSY
    try:
        try:
            folder = new_run_folder(options.out, prefix='run', name=options.name)
        except RunFolderError as exc:
            print(f'bringup: error: {exc}', file=sys.stderr)
            return EXIT_USAGE
        env['ROS_DOMAIN_ID'] = str(lease.domain_id)
        return _run(options, params, pattern, scenario, len(loaded), folder, lease.domain_id,
                    env)
    finally:
        lease.release()


def _run(options: argparse.Namespace, params: Path, pattern: Path, scenario, targets: int,
         folder: Path, domain_id: int, env: Dict[str, str]) -> int:
    """Start, supervise, judge one run in its folder; return the exit status."""
    run_id = new_run_id(folder.name)
    bag = folder / BAG_NAME
    plan = graph_plan(params, pattern, bag, options.mode, composed=options.composed,
                      run_id=run_id, tick_log=bag.with_name(bag.name + TICKS_SUFFIX),
                      nice=options.nice, rt_priority=options.rt_priority,
                      clock_period_ticks=options.clock_period_ticks,
                      status_file=folder / STATUS_FILE, end_note=folder / END_NOTE_FILE,
                      preflight_done=scenario.sim.preflight)
    plan.targets_total = targets
    print(f'bringup: {options.mode} run of {pattern.name} with {params.name} on ROS_DOMAIN_ID '
          f'{domain_id}, run id {run_id}; output {folder}', flush=True)
    outcome = supervise(plan, folder / 'logs', env=env,
                        timeouts=timeouts_for(scenario, options.timeout, options.mode))
    write_cpu_report(bag.with_name(bag.name + CPU_SUFFIX), outcome, options.mode)
    exits = ', '.join(f'{n}: {c}' for n, c in outcome.exits.items())
    print(f'bringup: {outcome.message} after {outcome.wall_s:.1f} s wall ({exits})', flush=True)
    if outcome.failed_child:
        print(f'bringup: last lines of {folder / "logs" / (outcome.failed_child + ".log")}:',
              file=sys.stderr)
        for line in outcome.failed_tail:
            print(f'  | {line}', file=sys.stderr)
    status, reason = _finish(outcome, bag, folder, options, params, pattern)
    _write_run_file(folder / RUN_FILE, run_id, domain_id, outcome, status, reason)
    if status == EXIT_OK:
        print(f'bringup: OK: {outcome.message}; every limit met, every target reached')
    else:
        sys.stdout.flush()
        print(f'bringup: FAILED: {reason}', file=sys.stderr, flush=True)
    return status


def _finish(outcome: RunOutcome, bag: Path, folder: Path, options: argparse.Namespace,
            params: Path, pattern: Path) -> tuple[int, str]:
    """Reindex a cut bag, report, judge the metrics; return (exit status, one-line reason)."""
    repaired = reindex_if_cut(bag)
    if repaired:
        print(f'bringup: {repaired}', flush=True)
    counts = print_counts(bag.with_name(bag.name + '.counts.json'))
    mcap = bag / f'{bag.name}_0.mcap'
    if mcap.is_file():
        print(f'bringup: recording {mcap}'
              + (f' ({counts.get("written_total", "?")} messages)' if counts else ''))
    failed = EXIT_INTERRUPTED if outcome.interrupted else EXIT_RUN_FAILED
    if not outcome.started or not mcap.is_file():
        return failed, outcome.message
    if options.no_report:
        return (EXIT_OK, outcome.message) if outcome.ok else (failed, outcome.message)
    status = run_report(bag, folder, params, pattern, plots=not options.no_plots)
    if status != 0:
        print(f'bringup: the report failed (exit {status}); the recording is {mcap}',
              file=sys.stderr)
        return (failed if not outcome.ok else EXIT_REPORT_FAILED,
                f'{outcome.message}; the report failed (exit {status})')
    print(f'bringup: metrics {folder / "metrics.json"}'
          + ('' if options.no_plots else f'; plots {folder}/*.png'))
    from dualstage_sim.verdict import run_problems, verdict_line
    try:
        metrics = json.loads((folder / 'metrics.json').read_text(encoding='utf-8'))
    except (OSError, ValueError) as exc:
        return failed, f'{outcome.message}; metrics unreadable: {exc}'
    problems = run_problems(metrics)
    if not outcome.ok:
        return failed, '; '.join([outcome.message, *problems])
    if problems:
        return EXIT_RUN_FAILED, verdict_line(problems)
    return EXIT_OK, outcome.message


def _write_run_file(path: Path, run_id: str, domain_id: int, outcome: RunOutcome, status: int,
                    reason: str) -> None:
    """Write run.json: what identifies the run and how it ended."""
    report = {'run_id': run_id, 'ros_domain_id': domain_id, 'exit_status': status,
              'ok': status == EXIT_OK, 'reason': reason, 'message': outcome.message,
              'end_event': outcome.end_event, 'sim_exit': outcome.sim_exit,
              'died': outcome.died, 'interrupted': outcome.interrupted,
              'safe_stop': outcome.safe_stop, 'exits': outcome.exits}
    try:
        path.write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
    except OSError as exc:
        print(f'bringup: cannot write {path}: {exc}', file=sys.stderr)


if __name__ == '__main__':
    raise SystemExit(main())
