"""Bringup: start the graph (recorder, governor, mpc, fine, sim) as processes and summarise."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import datetime
import json
import os
from pathlib import Path
import re
import signal
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence

from dualstage_common import topics
from dualstage_common.cli import EXECUTOR_ENV, make_parser, parse_args
from dualstage_common.scheduling import RT_PRIORITY_ENV
from dualstage_bringup.process_group import LogFollower, ProcessGroup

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
# starts the run; /dualstage/state comes from the sim itself.
PRE_SIM_TOPICS = (topics.REF, topics.COARSE_REF, topics.EVENTS, topics.COARSE_CMD,
                  topics.FINE_CMD)

STATE_SUBSCRIBERS = 4  # governor, mpc, fine, recorder

EXECUTORS = ('events', 'single')

EXIT_OK = 0
EXIT_RUN_FAILED = 1      # a node failed, the run timed out or did not finish
EXIT_USAGE = 2           # bad arguments, parameters, pattern or missing executables
EXIT_REPORT_FAILED = 3   # the run completed and was recorded, but the report failed
EXIT_INTERRUPTED = 130   # Ctrl-C / SIGTERM: everything was stopped

TICKS_SUFFIX = '.ticks.json'  # the sim's realtime timing report, next to the bag
CPU_SUFFIX = '.cpu.json'      # CPU time per process, next to the bag
READY_RE = re.compile(r'^recorder: ready\b')
SIM_END_RE = re.compile(r'\[sim\]: run (.*) at tick (\d+)')
MATCHED_RE = re.compile(r'^recorder: matched (\S+) \((\d+) publishers?\)')
TAIL_LINES = 15
NODES_GONE_GRACE_S = 5.0  # every node exited 0 and the recorder still waits: give up after


class Interrupted(Exception):
    """Bringup got SIGINT, SIGTERM or SIGHUP."""


@dataclass
class ChildCommand:
    """One process of the graph: its name (log file name) and full command line."""

    name: str
    argv: List[str]
    nice: int = 0  # scheduling niceness of the process (bringup --nice)
    rt_priority: int = 0  # > 0: SCHED_FIFO at this priority (bringup --rt-priority)


@dataclass
class GraphPlan:
    """The graph to start: the recorder, the nodes started before the sim, the sim."""

    recorder: ChildCommand
    nodes: List[ChildCommand]
    last: ChildCommand
    match_topics: Sequence[str] = PRE_SIM_TOPICS


@dataclass
class Timeouts:
    """Wall-clock limits of a bringup run [s]."""

    ready_s: float = 30.0     # recorder up and subscribed
    match_s: float = 30.0     # recorder matched the publishers of the nodes started before sim
    run_s: float = 600.0      # sim started -> recorder finished
    int_s: float = 5.0        # SIGINT -> SIGTERM
    term_s: float = 3.0       # SIGTERM -> SIGKILL


@dataclass
class RunOutcome:
    """How a supervised run ended."""

    ok: bool
    message: str
    finished: bool = False
    wall_s: float = 0.0
    exits: Dict[str, Optional[int]] = field(default_factory=dict)
    failed_child: Optional[str] = None
    failed_tail: List[str] = field(default_factory=list)
    interrupted: bool = False
    safe_stop: bool = False          # the sim ended the run in a safe stop (a node was gone)
    died: List[str] = field(default_factory=list)   # controllers that died during the run
    cpu: Dict[str, Dict[str, Optional[float]]] = field(default_factory=dict)
    run_wall_s: Optional[float] = None  # sim started -> recorder done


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
               grace_s: float = 1.0, tick_log: Optional[Path] = None, composed: str = 'none',
               nice: int = 0, rt_priority: int = 0, clock_period_ticks: Optional[int] = None,
               find: Callable[[str, str], Path] = find_executable) -> GraphPlan:
    """
    Return the command lines of the five processes (see the README, bringup).

    tick_log: where the sim writes its realtime timing report (dualstage_sim.tick_stats).
    composed: 'none' (a process per node), 'all' (governor, mpc, fine and sim in one
    process, dualstage_bringup graph) or 'split' (governor + mpc, then fine + sim).
    nice: niceness of the processes on the 1 kHz loop (sim and fine, or the composed graph).
    rt_priority: > 0 puts the same processes in SCHED_FIFO at that priority (once set up),
    the governor and mpc at rt_priority - 10 (at least 1).
    clock_period_ticks: overrides sim.clock_period_ticks (/clock every that many ticks).
    """
    # sim.mode goes to every node: the fine node computes only the newest state in realtime
    common = ['--ros-args', '--params-file', str(params), '-p', 'use_sim_time:=true',
              '-p', f'sim.mode:={mode}']
    tick_arg = ['-p', f'tick_log_file:={tick_log}'] if tick_log else []
    if clock_period_ticks is not None:
        tick_arg += ['-p', f'sim.clock_period_ticks:={clock_period_ticks}']
    if composed not in COMPOSITIONS:
        raise ValueError(f'composed: one of {COMPOSITIONS}, got {composed!r}')
    exe = {name: str(find(pkg, name))
           for pkg, name in (GRAPH if composed == 'none' else COMPOSED_GRAPH)}
    recorder = ChildCommand('recorder', [
        # no use_sim_time: stamps come from the headers; no /clock subscription needed
        exe['recorder'], '--out', str(bag), '--stop-on-finished', '--grace', str(grace_s),
        '--params', str(params), '--pattern', str(pattern)])
    if composed == 'all':
        # one process; graph_cli gives the sim use_sim_time false and waits for the
        # recorder's subscriptions itself, so the supervisor matches nothing first
        return GraphPlan(recorder=recorder, nodes=[], match_topics=(), last=ChildCommand(
            'graph', [exe['graph'], *common, '-p', f'pattern_file:={pattern}', *tick_arg],
            nice=nice, rt_priority=rt_priority))
    # the 40 Hz controllers below the 1 kHz loop but above the normal class: their commands
    # and the fine reference are due within a period, and under load a solve or a governor
    # step must not wait behind other work for that long
    slow_rt = max(rt_priority - 10, 1) if rt_priority > 0 else 0
    if composed == 'split':
        slow = ChildCommand('governor_mpc', [exe['graph'], '--nodes', 'governor,mpc', *common,
                                             '-p', f'pattern_file:={pattern}'],
                            rt_priority=slow_rt)
        fast = ChildCommand('fine_sim', [exe['graph'], '--nodes', 'fine,sim', *common,
                                         '-p', f'pattern_file:={pattern}', *tick_arg],
                            nice=nice, rt_priority=rt_priority)
        return GraphPlan(recorder=recorder, nodes=[slow], last=fast,
                         match_topics=(topics.REF, topics.COARSE_REF, topics.EVENTS,
                                       topics.COARSE_CMD))
    return GraphPlan(
        recorder=recorder,
        nodes=[
            ChildCommand('governor', [exe['governor'], *common,
                                      '-p', f'pattern_file:={pattern}'], rt_priority=slow_rt),
            ChildCommand('mpc', [exe['mpc'], *common], rt_priority=slow_rt),
            ChildCommand('fine', [exe['fine'], *common], nice=nice, rt_priority=rt_priority),
        ],
        # the sim owns /clock: it runs on its own (steady/wall) time, not on /clock. It starts
        # tick 0 once every /dualstage/state subscriber of this graph is matched: governor,
        # mpc, fine and the recorder.
        last=ChildCommand('sim', [exe['sim'], '--ros-args', '--params-file', str(params),
                                  '-p', 'use_sim_time:=false', '-p', f'sim.mode:={mode}',
                                  '-p', f'pattern_file:={pattern}',
                                  '-p', f'sim.start_subscribers:={STATE_SUBSCRIBERS}',
                                  *tick_arg], nice=nice, rt_priority=rt_priority),
    )


class Supervisor:
    """Start a GraphPlan in a ProcessGroup, wait for the end of the run, stop everything."""

    def __init__(self, plan: GraphPlan, log_dir: Path, *, timeouts: Timeouts = Timeouts(),
                 env: Optional[Dict[str, str]] = None,
                 say: Callable[[str], None] = lambda text: print(f'bringup: {text}',
                                                                 flush=True)) -> None:
        self.plan = plan
        self.timeouts = timeouts
        self.group = ProcessGroup(log_dir)
        self.env = env
        self.say = say
        self.hurry = False
        self.stopping = False
        self._matched: Dict[str, int] = {}
        self._ready = False
        self._follower: Optional[LogFollower] = None
        self._died: List[str] = []
        self._sim_outcome: Optional[RunOutcome] = None
        self._cpu_at_start: Dict[str, Optional[float]] = {}
        self.run_started_at: Optional[float] = None
        self.run_ended_at: Optional[float] = None

    # -- helpers ----------------------------------------------------------------------------
    def _start(self, command: ChildCommand) -> None:
        env = self.env
        if command.rt_priority > 0:  # the node process switches itself once it is set up
            env = dict(os.environ if env is None else env)
            env[RT_PRIORITY_ENV] = str(command.rt_priority)
        child = self.group.start(command.name, command.argv, env=env, nice=command.nice)
        self.say(f'started {command.name} (pid {child.pid}), log {child.log_path}')

    def _read_recorder(self) -> None:
        for line in self._follower.new_lines():
            if READY_RE.match(line):
                self._ready = True
            match = MATCHED_RE.match(line)
            if match:
                self._matched[match.group(1)] = int(match.group(2))

    def _failure(self, *, running_phase: bool) -> Optional[RunOutcome]:
        """
        Return a failed outcome if a child exited when it should not have, else None.

        Before the sim is started any exit is a failure. While the run goes on, the recorder
        ending with 0 is the normal end (the caller's condition) and a node ending with 0 is
        accepted (e.g. a sim that stops after the end of the run). A controller (governor,
        mpc, fine) killed by a signal is the sim's to handle: its watchdog stops the plants
        safely and ends the run (README, "What happens when"), so supervision goes on. A
        node that exits with an error status said why: that ends the run, as does the sim
        or the recorder ending non-zero.
        """
        recorder = self.plan.recorder.name
        for child in self.group.exited():
            if running_phase and child.returncode == 0:
                continue
            if running_phase and child.name not in (recorder, self.plan.last.name) and \
                    child.returncode is not None and child.returncode < 0:
                if child.name not in self._died:
                    self._died.append(child.name)
                    self.say(f'{child.name} died ({child.describe_exit()}); the sim\'s '
                             'watchdog takes over')
                continue
            if running_phase and child.name == self.plan.last.name:
                if self._sim_outcome is None:
                    self._sim_outcome = self._sim_ended(child)
                if self._sim_outcome.safe_stop:
                    continue        # the recorder ends by itself on the sim's ABORTED event
                return self._sim_outcome
            what = 'exited early' if child.name != recorder or not running_phase else 'failed'
            return RunOutcome(False, f'{child.name} {what} ({child.describe_exit()})',
                              failed_child=child.name, failed_tail=child.tail(TAIL_LINES))
        if running_phase:
            nodes = [c for c in self.group.children if c.name != recorder]
            if nodes and not any(c.running for c in nodes):
                last_exit = max(c.exited_at for c in nodes)
                if time.monotonic() - last_exit > NODES_GONE_GRACE_S:
                    return RunOutcome(
                        False, 'every node exited but the recorder saw no FINISHED or STALLED '
                        'event', failed_child=recorder, failed_tail=self.group.child(
                            recorder).tail(TAIL_LINES))
        return None

    def _sim_ended(self, sim) -> RunOutcome:
        """Return the outcome of a sim that exited non-zero: a safe stop, or a failure."""
        status = None
        for line in reversed(sim.tail(TAIL_LINES)):
            match = SIM_END_RE.search(line)
            if match:
                status = match.group(1)
                break
        if status is not None and status.startswith('safe stop'):
            return RunOutcome(False, f'the run ended in a {status}', failed_child=sim.name,
                              failed_tail=sim.tail(TAIL_LINES), safe_stop=True,
                              died=list(self._died))
        what = f'the run ended {status}' if status else f'sim failed ({sim.describe_exit()})'
        return RunOutcome(False, what, failed_child=sim.name, failed_tail=sim.tail(TAIL_LINES),
                          died=list(self._died))

    def sample_cpu(self) -> None:
        """Read every running child's CPU time (kept per child after its exit)."""
        for child in self.group.children:
            if child.exited_at is None:
                child.read_cpu_s()

    def cpu_report(self) -> Dict[str, Dict[str, Optional[float]]]:
        """
        Return per child: CPU time in total and during the run (since the sim started) [s].

        Sampled every 50 ms: the CPU a child spends after its last sample is not counted.
        """
        report = {}
        for child in self.group.children:
            base = self._cpu_at_start.get(child.name)
            total = child.cpu_s
            run = None if total is None or base is None else total - base
            report[child.name] = {'pid': child.pid, 'cpu_s': total, 'cpu_run_s': run}
        return report

    def _wait_until(self, condition: Callable[[], bool], timeout_s: float,
                    *, running_phase: bool) -> Optional[RunOutcome]:
        deadline = time.monotonic() + timeout_s
        while not condition():
            self.sample_cpu()
            failure = self._failure(running_phase=running_phase)
            if failure is not None:
                return failure
            if time.monotonic() >= deadline:
                return RunOutcome(False, 'timeout')
            time.sleep(0.05)
            self._read_recorder()
        return None

    # -- run --------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        """Start, supervise and stop the graph; Ctrl-C/SIGTERM end it cleanly."""
        start = time.monotonic()
        outcome: RunOutcome
        try:
            outcome = self._run()
        except Interrupted as exc:
            outcome = RunOutcome(False, f'interrupted ({exc}); every process stopped',
                                 interrupted=True)
            self.say(f'interrupted ({exc}): stopping every process')
        finally:
            self.stopping = True  # a signal from now on only hurries the stop
            # the sim first (no new data), the controllers, the recorder last (it closes
            # the recording with everything that was published)
            names = [c.name for c in [self.plan.last, *reversed(self.plan.nodes)]]
            self.group.stop([names, [self.plan.recorder.name]],
                            int_timeout_s=self.timeouts.int_s,
                            term_timeout_s=self.timeouts.term_s,
                            hurry=lambda: self.hurry)
        outcome.exits = {c.name: c.returncode for c in self.group.children}
        outcome.cpu = self.cpu_report()
        if self.run_started_at is not None and self.run_ended_at is not None:
            outcome.run_wall_s = self.run_ended_at - self.run_started_at
        outcome.wall_s = time.monotonic() - start
        for child in self.group.children:
            if child.stopped_by in ('SIGTERM', 'SIGKILL'):
                self.say(f'{child.name} needed {child.stopped_by} ({child.describe_exit()})')
        return outcome

    def _run(self) -> RunOutcome:
        plan = self.plan
        self._start(plan.recorder)
        self._follower = LogFollower(self.group.child(plan.recorder.name).log_path)
        failure = self._wait_until(lambda: self._ready, self.timeouts.ready_s,
                                   running_phase=False)
        if failure is not None:
            if failure.message == 'timeout':
                child = self.group.child(plan.recorder.name)
                return RunOutcome(False, f'recorder not ready after {self.timeouts.ready_s} s',
                                  failed_child=child.name, failed_tail=child.tail(TAIL_LINES))
            return failure
        for command in plan.nodes:
            self._start(command)
        wanted = list(plan.match_topics)
        failure = self._wait_until(
            lambda: all(self._matched.get(t, 0) > 0 for t in wanted), self.timeouts.match_s,
            running_phase=False)
        if failure is not None and failure.message != 'timeout':
            return failure
        if failure is not None:
            missing = [t for t in wanted if self._matched.get(t, 0) == 0]
            self.say(f'warning: recorder has no publisher on {", ".join(missing)} after '
                     f'{self.timeouts.match_s} s; starting {plan.last.name} anyway')
        self.sample_cpu()
        self._cpu_at_start = {c.name: c.cpu_s for c in self.group.children}
        self.run_started_at = time.monotonic()
        self._start(plan.last)
        self._cpu_at_start[plan.last.name] = None  # its run-time CPU: its own tick report
        recorder = self.group.child(plan.recorder.name)
        failure = self._wait_until(lambda: not recorder.running, self.timeouts.run_s,
                                   running_phase=True)
        self.run_ended_at = time.monotonic()
        if failure is not None and failure.message == 'timeout':
            return RunOutcome(False, f'the run did not finish within {self.timeouts.run_s} s')
        if failure is not None:
            return failure
        if recorder.returncode != 0:
            return RunOutcome(False, f'recorder failed ({recorder.describe_exit()})',
                              failed_child=recorder.name, failed_tail=recorder.tail(TAIL_LINES))
        if self._sim_outcome is not None:
            return self._sim_outcome
        return RunOutcome(True, 'the run finished', finished=True, died=list(self._died))


def build_parser() -> argparse.ArgumentParser:
    """Return the bringup command line."""
    parser = make_parser('bringup', __doc__)
    parser.add_argument('--params', default='config/default.yaml',
                        help='ROS 2 params YAML for every node (default: %(default)s)')
    parser.add_argument('--pattern', default='config/patterns/grid.csv',
                        help='target pattern CSV (default: %(default)s)')
    parser.add_argument('--out', default='out',
                        help='folder for the recording, logs/, metrics and plots '
                        '(default: %(default)s)')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='sim time mode (default: %(default)s)')
    parser.add_argument('--bag', default=None, metavar='NAME',
                        help='name of the bag directory inside --out (default: '
                        'run_YYYYmmdd-HHMMSS; an existing one is refused)')
    parser.add_argument('--timeout', type=float, default=600.0, metavar='S',
                        help='wall seconds from the sim start to the end of the run '
                        '(default: %(default)s)')
    parser.add_argument('--no-report', action='store_true',
                        help='record only; do not run the report')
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


def _validate_inputs(params: Path, pattern: Path) -> Optional[str]:
    """Return an error message if the params file or pattern is refused (offline check)."""
    for path, what in ((params, '--params'), (pattern, '--pattern')):
        if not path.is_file():
            return f'{what}: no such file: {path}'
    try:
        from dualstage_common.params import ParamError
        from dualstage_common.pattern import PatternError
        from dualstage_sim.scenario import Scenario
    except ImportError:  # cores not there: the nodes will check at start
        return None
    try:
        Scenario.from_yaml(params).load_pattern(pattern)
    except (ParamError, PatternError) as exc:
        return str(exc)
    return None


def run_report(bag: Path, out: Path, params: Path, pattern: Path) -> int:
    """
    Run the report (metrics JSON, plots) on the recording in this process; return its status.

    report_cli takes the recording as its positional argument; the params and pattern are
    passed explicitly (the recorder also stores them in the MCAP as attachments).
    """
    from dualstage_sim import report_cli
    argv = [str(bag), '--params', str(params), '--pattern', str(pattern), '--out', str(out)]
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

    SIGINT, SIGTERM or SIGHUP end the run: every child is stopped (SIGINT, SIGTERM, SIGKILL)
    and the outcome says interrupted; another signal during the stop goes straight to SIGKILL.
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
    print(f'{"topic":<24} {"received":>9} {"written":>9}')
    for topic, row in report.get('topics', {}).items():
        print(f'{topic:<24} {row["received"]:>9} {row["written"]:>9}')
    return report


def main(args: Sequence[str] | None = None) -> int:
    """Run the graph end to end; return the exit status (see the EXIT_* constants)."""
    options, ros_argv = parse_args(build_parser(), args)
    if len(ros_argv) > 1:
        print('bringup: --ros-args are not used (each node gets --params-file)',
              file=sys.stderr)
    params = Path(options.params).resolve()
    pattern = Path(options.pattern).resolve()
    out = Path(options.out).resolve()
    error = _validate_inputs(params, pattern)
    if error is not None:
        print(f'bringup: error: {error}', file=sys.stderr)
        return EXIT_USAGE
    name = options.bag or datetime.datetime.now().strftime('run_%Y%m%d-%H%M%S')
    bag = out / name
    if bag.exists():
        print(f'bringup: error: {bag} exists; pass another --bag', file=sys.stderr)
        return EXIT_USAGE
    try:
        plan = graph_plan(params, pattern, bag, options.mode, composed=options.composed,
                          tick_log=bag.with_name(bag.name + TICKS_SUFFIX),
                          nice=options.nice, rt_priority=options.rt_priority,
                          clock_period_ticks=options.clock_period_ticks)
    except FileNotFoundError as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    env[EXECUTOR_ENV] = options.executor
    print(f'bringup: {options.mode} run of {pattern.name} with {params.name}; recording {bag}',
          flush=True)
    outcome = supervise(plan, out / 'logs', timeouts=Timeouts(run_s=options.timeout), env=env)
    write_cpu_report(bag.with_name(bag.name + CPU_SUFFIX), outcome, options.mode)
    exits = ', '.join(f'{n}: {c}' for n, c in outcome.exits.items())
    print(f'bringup: {outcome.message} after {outcome.wall_s:.1f} s wall ({exits})', flush=True)
    if outcome.failed_child:
        print(f'bringup: last lines of {out / "logs" / (outcome.failed_child + ".log")}:',
              file=sys.stderr)
        for line in outcome.failed_tail:
            print(f'  | {line}', file=sys.stderr)
    return _finish(outcome, bag, out, options)


def _finish(outcome: RunOutcome, bag: Path, out: Path, options: argparse.Namespace) -> int:
    counts = print_counts(bag.with_name(bag.name + '.counts.json'))
    mcap = bag / f'{bag.name}_0.mcap'
    if mcap.is_file():
        print(f'bringup: recording {mcap}'
              + (f' ({counts.get("written_total", "?")} messages)' if counts else ''))
    if outcome.interrupted:
        return EXIT_INTERRUPTED
    if not outcome.ok and not (outcome.safe_stop and mcap.is_file()):
        return EXIT_RUN_FAILED
    if options.no_report:
        return EXIT_RUN_FAILED if outcome.safe_stop else EXIT_OK
    status = run_report(bag, out, Path(options.params).resolve(),
                        Path(options.pattern).resolve())
    if status != 0:
        print(f'bringup: the report failed (exit {status}); the recording is {mcap}',
              file=sys.stderr)
        return EXIT_REPORT_FAILED
    print(f'bringup: metrics {out / "metrics.json"}; plots {out}/*.png')
    # a safe stop is recorded and reported, but it is not a finished run
    return EXIT_RUN_FAILED if outcome.safe_stop else EXIT_OK


if __name__ == '__main__':
    raise SystemExit(main())
