"""
Supervise one run of the graph's processes: start in order, watch, end, stop (ROS-free).

What happened is learnt from exit statuses (the sim's is a dualstage_common.run_outcome.RunEnd)
and from the recorder's status file (the events on /dualstage/events it recorded), never
from log text. Once the sim has ended, the rest of the graph is stopped within a bounded
time. A stop requested while the stages move (Ctrl-C, the recorder lost, the time limit)
first stops the governor, so that the sim's watchdog brakes both stages to rest (safe stop,
ABORTED event) before the other processes go.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import time
from typing import Callable, Dict, List, Optional, Sequence

from dualstage_bringup.process_group import Child, ProcessGroup
from dualstage_common.run_outcome import RunEnd, run_end_of
from dualstage_common.scheduling import RT_PRIORITY_ENV

TAIL_LINES = 15
POLL_S = 0.05
PROGRESS_PERIOD_S = 2.0    # a progress line at least this often while the run goes on
DRAIN_S = 3.0              # after the sim's exit: the recorder's last messages, at most
# A sim whose exit status says an end event was published (FINISHED, STALLED, SAFE_STOP) is
# followed until the recorder has that event, not only until its counts go quiet: a loaded
# recorder was seen to take no message for 0.6 s and get the FINISHED event after it, and
# bringup then wrote an end note ("without an end event") into a finished run's bag.
END_EVENT_S = 10.0         # after the sim's exit: the end event it published, at most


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
    """
    The graph to start: the recorder, the nodes started before the sim, the sim (last).

    status_file: the recorder's status JSON (ready, matched, sim time, end event).
    end_note: where bringup writes why the run ended when the sim could not say it (the
    recorder records it as an ABORTED event when it closes the bag).
    brake_first: the process holding the governor (stopped first for a safe stop), or None
    when the governor shares the sim's process.
    """

    recorder: ChildCommand
    nodes: List[ChildCommand]
    last: ChildCommand
    match_topics: Sequence[str] = ()
    status_file: Optional[Path] = None
    end_note: Optional[Path] = None
    brake_first: Optional[str] = 'governor'
    targets_total: Optional[int] = None


@dataclass
class Timeouts:
    """Wall-clock limits of a bringup run [s]."""

    ready_s: float = 30.0     # recorder up and subscribed
    match_s: float = 30.0     # recorder matched the publishers of the nodes started before sim
    run_s: float = 600.0      # sim started -> sim ended
    brake_s: float = 20.0     # governor stopped -> the sim braked to rest and ended
    int_s: float = 5.0        # SIGINT -> SIGTERM
    term_s: float = 3.0       # SIGTERM -> SIGKILL
    drain_s: float = DRAIN_S  # sim ended -> recorder stopped
    end_event_s: float = END_EVENT_S   # sim ended with an end event -> the recorder has it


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
    safe_stop: bool = False          # the sim ended the run in a safe stop
    started: bool = False            # the sim was started (something may have moved)
    died: List[str] = field(default_factory=list)   # controllers that ended during the run
    end_event: Optional[dict] = None  # the end event the recorder recorded (kind, cause...)
    sim_exit: Optional[int] = None
    cpu: Dict[str, Dict[str, Optional[float]]] = field(default_factory=dict)
    run_wall_s: Optional[float] = None  # sim started -> sim ended
    recorder_failed: bool = False


def read_status(path: Optional[Path]) -> Optional[dict]:
    """Return the recorder's status (None if missing or half-read: it is replaced whole)."""
    if path is None:
        return None
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return None


def sim_outcome(returncode: Optional[int], end: Optional[dict], describe: str) -> RunOutcome:
    """
    Return the outcome of a run from the sim's exit status and the recorded end event.

    The event carries the cause (FINISHED, STALLED, ABORTED = safe stop); the status says
    how the sim ended (RunEnd; negative: killed by a signal; 1 an error, 2 refused input).
    """
    kind = end.get('kind') if end else None
    cause = str(end.get('cause', '')) if end else ''
    code = run_end_of(returncode)
    if code is RunEnd.FINISHED and kind in (None, 'FINISHED'):
        return RunOutcome(True, 'the run finished', finished=True, sim_exit=returncode,
                          end_event=end)
    if kind == 'ABORTED' or code is RunEnd.SAFE_STOP:
        text = cause if cause.startswith('safe stop') else f'safe stop: {cause}' if cause \
            else f'safe stop (sim {describe}; its ABORTED event was not recorded)'
        return RunOutcome(False, f'the run ended in a {text}', safe_stop=True,
                          sim_exit=returncode, end_event=end)
    if kind == 'STALLED' or code is RunEnd.STALLED:
        return RunOutcome(False, f'the governor STALLED: {cause or "no progress"}',
                          sim_exit=returncode, end_event=end)
    if code is RunEnd.TIMEOUT:
        return RunOutcome(False, 'the run timed out: sim.max_run_time_s of sim time ran out',
                          sim_exit=returncode, end_event=end)
    if code is RunEnd.NOT_STARTED:
        return RunOutcome(False, 'the run never started: the controllers did not all come '
                          '(sim.start_timeout_s)', sim_exit=returncode, end_event=end)
    if returncode is not None and returncode < 0:
        return RunOutcome(False, f'sim {describe} without ending the run (no safe stop)',
                          sim_exit=returncode, end_event=end)
    if returncode == 2:
        return RunOutcome(False, 'sim refused its parameters or pattern (exit 2)',
                          sim_exit=returncode, end_event=end)
    return RunOutcome(False, f'sim failed ({describe})', sim_exit=returncode, end_event=end)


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
        self.status: Optional[dict] = None
        self._status_at = 0.0
        self._died: List[str] = []
        self._cpu_at_start: Dict[str, Optional[float]] = {}
        self._progress_at = 0.0
        self._first_state: Optional[tuple] = None   # (wall, sim time) of the first state seen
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

    def _child(self, name: str) -> Child:
        return self.group.child(name)

    def _read_status(self, force: bool = False) -> Optional[dict]:
        now = time.monotonic()
        if force or now - self._status_at >= 0.1:
            self._status_at = now
            status = read_status(self.plan.status_file)
            if status is not None:
                self.status = status
                if self._first_state is None and status.get('sim_time_s') is not None:
                    self._first_state = (now, status['sim_time_s'])
        return self.status

    def _failed(self, child: Child, what: str, **kwargs) -> RunOutcome:
        return RunOutcome(False, f'{child.name} {what} ({child.describe_exit()})',
                          failed_child=child.name, failed_tail=child.tail(TAIL_LINES), **kwargs)

    def _early_exit(self) -> Optional[RunOutcome]:
        """Before the sim starts, any exit is a failure."""
        for child in self.group.exited():
            return self._failed(child, 'exited early')
        return None

    def _wait_until(self, condition: Callable[[], bool], timeout_s: float) -> Optional[str]:
        """Wait for condition (before the run); return 'timeout', 'exit' or None."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._read_status()
            if condition():
                return None
            self.sample_cpu()
            if self.group.exited():
                return 'exit'
            if time.monotonic() >= deadline:
                return 'timeout'
            time.sleep(POLL_S)

    def progress_line(self) -> str:
        """
        Return the progress line: sim time, targets (ref) reached, x real time.

        x real time: sim time over wall time since the first state was seen (the sim's own
        start-up is not in it); wall: since the sim process was started.
        """
        status = self.status or {}
        sim_s = status.get('sim_time_s')
        now = time.monotonic()
        wall = now - (self.run_started_at or now)
        total = self.plan.targets_total
        reached = status.get('targets_reached', 0)
        rate = 'waiting for the first state'
        if sim_s is not None and self._first_state is not None:
            since, sim0 = now - self._first_state[0], self._first_state[1]
            rate = f'{(sim_s - sim0) / since:.2f}x real time' if since > 0.5 else \
                'just started'
        sim_text = f'{sim_s:.2f} s' if sim_s is not None else '-'
        return (f'run: sim time {sim_text}, targets reached (ref) {reached}'
                f'{"/" + str(total) if total is not None else ""}, {rate}, '
                f'{wall:.1f} s wall')

    def _maybe_progress(self) -> None:
        now = time.monotonic()
        if now - self._progress_at >= PROGRESS_PERIOD_S:
            self._progress_at = now
            self.say(self.progress_line())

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

    # -- run --------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        """Start, supervise and stop the graph; Ctrl-C/SIGTERM end it with a safe stop."""
        start = time.monotonic()
        outcome: RunOutcome
        try:
            outcome = self._run()
        except Interrupted as exc:
            self.stopping = True  # a signal from now on only hurries the stop
            self.say(f'interrupted ({exc}): stopping the graph')
            outcome = self._interrupted(str(exc))
        self.stopping = True
        self._end_and_stop(outcome)
        outcome.exits = {c.name: c.returncode for c in self.group.children}
        outcome.cpu = self.cpu_report()
        if self.run_started_at is not None:
            outcome.run_wall_s = (self.run_ended_at or time.monotonic()) - self.run_started_at
        outcome.wall_s = time.monotonic() - start
        for child in self.group.children:
            if child.stopped_by in ('SIGTERM', 'SIGKILL'):
                self.say(f'{child.name} needed {child.stopped_by} ({child.describe_exit()})')
        return outcome

    def _run(self) -> RunOutcome:
        plan = self.plan
        self._start(plan.recorder)
        recorder = self._child(plan.recorder.name)
        why = self._wait_until(lambda: self.status is not None, self.timeouts.ready_s)
        if why == 'timeout':
            return RunOutcome(False, f'recorder not ready after {self.timeouts.ready_s} s',
                              failed_child=recorder.name, failed_tail=recorder.tail(TAIL_LINES))
        if why == 'exit':
            return self._early_exit()
        for command in plan.nodes:
            self._start(command)
        wanted = list(plan.match_topics)

        def matched() -> bool:
            counts = (self.status or {}).get('matched', {})
            return all(counts.get(t, 0) > 0 for t in wanted)

        why = self._wait_until(matched, self.timeouts.match_s)
        if why == 'exit':
            return self._early_exit()
        if why == 'timeout':
            counts = (self.status or {}).get('matched', {})
            missing = [t for t in wanted if counts.get(t, 0) == 0]
            self.say(f'warning: recorder has no publisher on {", ".join(missing)} after '
                     f'{self.timeouts.match_s} s; starting {plan.last.name} anyway')
        self.sample_cpu()
        self._cpu_at_start = {c.name: c.cpu_s for c in self.group.children}
        self.run_started_at = time.monotonic()
        self._progress_at = self.run_started_at
        self._start(plan.last)
        self._cpu_at_start[plan.last.name] = None  # its run-time CPU: its own tick report
        return self._watch_run()

    def _watch_run(self) -> RunOutcome:
        """While the sim runs: progress lines, note ended controllers; end with the sim."""
        plan = self.plan
        sim = self._child(plan.last.name)
        recorder = self._child(plan.recorder.name)
        deadline = self.run_started_at + self.timeouts.run_s
        while sim.running:
            self.sample_cpu()
            self._read_status()
            self._note_ended_controllers(sim.name, recorder.name)
            if not recorder.running:
                # the recording is gone: nothing of the rest would be kept; stop safely
                outcome = self._failed(recorder, 'failed', started=True, recorder_failed=True)
                self.say(f'{outcome.message}: stopping the run (the sim brakes first)')
                return self._brake(outcome)
            if time.monotonic() >= deadline:
                outcome = RunOutcome(False, f'the run did not finish within '
                                     f'{self.timeouts.run_s} s', started=True)
                self.say(f'{outcome.message}: stopping the run (the sim brakes first)')
                return self._brake(outcome)
            self._maybe_progress()
            time.sleep(POLL_S)
        # a controller that ended before the sim, seen only now (this loop may have been
        # descheduled past both exits): nothing has been stopped yet, so it ended on its own
        self._note_ended_controllers(sim.name, recorder.name)
        return self._sim_ended()

    def _note_ended_controllers(self, sim_name: str, recorder_name: str) -> None:
        """Note (once each, and say) the controllers that have exited during the run."""
        for child in self.group.exited():
            if child.name in (sim_name, recorder_name) or child.name in self._died:
                continue
            self._died.append(child.name)
            how = 'died' if (child.returncode or 0) < 0 else 'ended during the run'
            self.say(f'{child.name} {how} ({child.describe_exit()}); the sim\'s watchdog '
                     'takes over')

    def _sim_ended(self) -> RunOutcome:
        """The sim has exited: wait (bounded) for the recorder to see the end, judge it."""
        self.run_ended_at = time.monotonic()
        sim = self._child(self.plan.last.name)
        recorder = self._child(self.plan.recorder.name)
        expects_end = run_end_of(sim.returncode) in (RunEnd.FINISHED, RunEnd.STALLED,
                                                      RunEnd.SAFE_STOP)
        deadline = time.monotonic() + (max(self.timeouts.drain_s, self.timeouts.end_event_s)
                                       if expects_end else self.timeouts.drain_s)
        last_total, quiet = None, 0
        while recorder.running and time.monotonic() < deadline:
            status = self._read_status(force=True) or {}
            total = sum(status.get('received', {}).values())
            quiet = quiet + 1 if total == last_total else 0
            if status.get('end') is not None and quiet >= 1:
                break  # the end is there and nothing more arrived in the last period
            if status.get('end') is None and not expects_end and quiet >= 2:
                break  # no end event to wait for, and nothing more arrived
            last_total = total
            time.sleep(0.3)
        self._read_status(force=True)
        end = (self.status or {}).get('end')
        outcome = sim_outcome(sim.returncode, end, sim.describe_exit())
        outcome.started = True
        outcome.died = list(self._died)
        if not outcome.finished:
            outcome.failed_child = sim.name
            outcome.failed_tail = sim.tail(TAIL_LINES)
        if end is None:
            self._write_end_note(f'{outcome.message}: the sim exited '
                                 f'({sim.describe_exit()}) without an end event')
        self.say(self.progress_line())
        return outcome

    def _write_end_note(self, cause: str) -> None:
        """Tell the recorder why the run ended (it records an ABORTED event at its close)."""
        path = self.plan.end_note
        if path is None:
            return
        status = self.status or {}
        note = {'cause': cause, 'sim_time_s': status.get('sim_time_s')}
        tmp = path.with_name(path.name + '.tmp')
        try:
            tmp.write_text(json.dumps(note) + '\n', encoding='utf-8')
            os.replace(tmp, path)
        except OSError as exc:
            self.say(f'cannot write {path}: {exc}')

    def _brake(self, outcome: RunOutcome) -> RunOutcome:
        """
        Stop a moving run safely: stop the governor, let the sim brake to rest and end.

        Bounded by timeouts.brake_s; a sim still running then is stopped with the rest.
        """
        self.stopping = True
        sim = self._child(self.plan.last.name)
        first = self.plan.brake_first
        if sim.running and first is not None and self._child(first).running:
            self.say(f'stopping {first} first: the sim brakes both stages to rest')
            self.group.stop_some([first], int_timeout_s=self.timeouts.int_s,
                                 term_timeout_s=self.timeouts.term_s, hurry=lambda: self.hurry)
            deadline = time.monotonic() + self.timeouts.brake_s
            while sim.running and time.monotonic() < deadline and not self.hurry:
                self._read_status()
                time.sleep(POLL_S)
        if sim.running:
            self.run_ended_at = time.monotonic()
            return outcome
        ended = self._sim_ended()
        if ended.safe_stop:
            outcome.message += f'; {ended.message}'
            outcome.safe_stop = True
        outcome.end_event = ended.end_event
        outcome.sim_exit = ended.sim_exit
        outcome.died = ended.died
        return outcome

    def _interrupted(self, signal_name: str) -> RunOutcome:
        """Ctrl-C/SIGTERM: a started run gets a safe stop first; say what happened."""
        outcome = RunOutcome(False, f'interrupted ({signal_name})', interrupted=True,
                             started=self.run_started_at is not None)
        try:
            if outcome.started and self._child(self.plan.last.name).running:
                outcome = self._brake(outcome)
        except Interrupted:
            self.hurry = True
        if outcome.safe_stop:
            cause = (outcome.end_event or {}).get('cause', '')
            outcome.message = (f'interrupted ({signal_name}): the sim braked both stages to '
                               f'rest ({cause})')
        else:
            outcome.message = f'interrupted ({signal_name}); every process stopped'
            if outcome.started and self.plan.end_note is not None and not \
                    (self.status or {}).get('end'):
                self._write_end_note(f'interrupted ({signal_name}): the graph was stopped '
                                     'without a safe stop')
        return outcome

    def _end_and_stop(self, outcome: RunOutcome) -> None:
        """Stop the rest: the sim (if still up), the controllers, the recorder last."""
        names = [c.name for c in [self.plan.last, *reversed(self.plan.nodes)]]
        if outcome.started and self._child(self.plan.last.name).running and \
                (self.status or {}).get('end') is None:
            self._write_end_note(f'{outcome.message}: the sim was stopped by bringup')
        self.group.stop([names, [self.plan.recorder.name]],
                        int_timeout_s=self.timeouts.int_s, term_timeout_s=self.timeouts.term_s,
                        hurry=lambda: self.hurry)
        self._read_status(force=True)
        if self.run_ended_at is None and self.run_started_at is not None:
            self.run_ended_at = time.monotonic()
