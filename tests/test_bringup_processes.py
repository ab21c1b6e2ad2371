"""
Bringup's supervision with dummy children (ROS-free): outcomes, order, stops, no orphans.

Load: a child's Python SIGINT handler may take a while on a busy machine, so every SIGINT
timeout here is seconds (a prompt child ends at once; only the deaf ones wait it out), and
waits for children are bounded by progress with generous caps, never by their speed.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from dualstage_bringup import bringup_cli
from dualstage_bringup.bringup_cli import ChildCommand, GraphPlan, Supervisor, Timeouts
from dualstage_bringup.process_group import ProcessGroup
from dualstage_bringup.supervisor import sim_outcome
from dualstage_common.run_outcome import RunEnd

ROOT = Path(__file__).resolve().parent.parent
SIM_PATHS = [str(ROOT / p) for p in ('dualstage_common', 'dualstage_sim', 'dualstage_bag',
                                     'dualstage_bringup')]
pytestmark = pytest.mark.process
INT_S = 3.0      # SIGINT -> SIGTERM: time for a polite child's handler on a loaded machine

# A dummy child: writes its pid to PIDDIR/<name>, then behaves as asked. The dummy recorder
# keeps PIDDIR/status.json as the real one does (ready, matched, sim time, end event: the
# event a dummy sim "publishes" by writing PIDDIR/event.json) and, when stopped, copies the
# end note bringup left (PIDDIR/end-note.json) to PIDDIR/recorded-note.json.
CHILD = textwrap.dedent("""
    import json, os, signal, sys, time
    name, piddir, behaviour = sys.argv[1], sys.argv[2], sys.argv[3]
    path = lambda n: os.path.join(piddir, n)

    def alive(n):
        try:
            pid = int(open(path(n)).read())
            with open(f'/proc/{pid}/stat') as s:
                return s.read().rsplit(')', 1)[1].split()[0] != 'Z'
        except (OSError, ValueError):
            return False

    def started(n):
        try:
            return int(open(path(n)).read()) > 0
        except (OSError, ValueError):
            return False

    def write_json(n, data):
        open(path(n + '.tmp'), 'w').write(json.dumps(data))
        os.replace(path(n + '.tmp'), path(n))

    def event(kind, cause):
        write_json('event.json', {'kind': kind, 'step': 40, 'cause': cause,
                                  'sim_time_s': 1.0})

    # polite unless told otherwise, even when started with SIGINT ignored (a background job of
    # a non-interactive shell, e.g. `make test &` in a CI script, inherits SIG_IGN)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if 'ignore_int' in behaviour or 'ignore_all' in behaviour:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if 'ignore_all' in behaviour:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if 'grandchild' in behaviour:
        import subprocess
        grand = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'],
                                 stdin=subprocess.DEVNULL)
        open(path(name + '.grandchild'), 'w').write(str(grand.pid))
    open(path(name), 'w').write(str(os.getpid()))
    print(name, 'up', flush=True)
    if behaviour.startswith('fail'):
        if 'late' in behaviour:
            while not os.path.exists(path('sim')):
                time.sleep(0.02)
        time.sleep(0.3)
        print(name, 'cannot go on: simulated failure', file=sys.stderr, flush=True)
        sys.exit(3)
    if behaviour.startswith('recorder'):
        status = {'ready': True, 'matched': {}, 'received': {'/a': 0}, 'sim_time_s': None,
                  'targets_reached': 0, 'end': None}
        write_json('status.json', status)
        for topic in ('/a', '/b'):
            time.sleep(2.0 if 'slow' in behaviour else 0.1)
            status['matched'][topic] = 1
            write_json('status.json', status)
        stop = []
        signal.signal(signal.SIGINT, lambda *_: stop.append(1))
        while not stop:
            if 'die' in behaviour and os.path.exists(path('sim')):
                time.sleep(0.3)
                os.kill(os.getpid(), signal.SIGKILL)
            if alive('sim'):
                status['sim_time_s'], status['targets_reached'] = 1.0, 2
                status['received']['/a'] = 1000
            if os.path.exists(path('event.json')) and status['end'] is None and (
                    'lag' not in behaviour
                    or time.time() - os.path.getmtime(path('event.json')) > 1.5):
                status['end'] = json.load(open(path('event.json')))
            write_json('status.json', status)
            time.sleep(0.05)
        governor_alive = alive('governor')
        if os.path.exists(path('end-note.json')):
            os.replace(path('end-note.json'), path('recorded-note.json'))
        print(name, 'stopped; governor alive:', governor_alive, flush=True)
        sys.exit(0)
    if behaviour == 'sim_finish':
        time.sleep(0.5)
        event('FINISHED', 'the reference visited every target')
        sys.exit(0)
    if behaviour == 'sim_safe_stop':
        time.sleep(0.3)
        event('ABORTED', 'safe stop: no fine_cmd for tick 7 within 2.0 s (fine silent)')
        sys.exit(5)
    if behaviour == 'sim_die':
        time.sleep(0.3)
        os.kill(os.getpid(), signal.SIGKILL)
    if behaviour.startswith('sim_brake_when'):
        # the sim's watchdog: a controller gone -> brake to rest, ABORTED, exit SAFE_STOP
        gone = behaviour.rsplit('_', 1)[1]
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        while not started(gone):   # a loaded machine may start it after the sim
            time.sleep(0.02)
        while alive(gone):
            time.sleep(0.05)
        time.sleep(0.2)
        event('ABORTED', f'safe stop: no coarse_ref for step 9 within 2.0 s ({gone} silent)')
        sys.exit(5)
    try:
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        print(name, 'SIGINT: clean stop', flush=True)
""")


def child_argv(name, piddir, behaviour='plain'):
    """Return the command line of a dummy child."""
    return [sys.executable, '-c', CHILD, name, str(piddir), behaviour]


def alive(pid):
    """Return True if process pid exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as stream:
            return stream.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def wait_for_files(piddir, names, timeout=60.0):
    """Wait until every PIDDIR/<name> exists; return the pids."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all((piddir / n).is_file() and (piddir / n).read_text() for n in names):
            return {n: int((piddir / n).read_text()) for n in names}
        time.sleep(0.02)
    raise AssertionError(f'children did not start: {sorted(os.listdir(piddir))}')


def wait_gone(pids, timeout=30.0):
    """Wait until none of pids is alive; return the survivors."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.02)
    return [p for p in pids if alive(p)]


def test_escalation_int_term_kill_and_grandchildren(tmp_path):
    """SIGINT stops a normal child; SIGTERM one ignoring SIGINT; SIGKILL one ignoring both."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    group = ProcessGroup(tmp_path / 'logs')
    behaviours = {'polite': 'plain', 'deaf_int': 'ignore_int', 'deaf_all': 'ignore_all',
                  'parent': 'plain grandchild'}
    for name, behaviour in behaviours.items():
        group.start(name, child_argv(name, piddir, behaviour))
    pids = wait_for_files(piddir, [*behaviours, 'parent.grandchild'])
    assert len({c.pgid for c in group.children}) == 1  # one group, not bringup's
    assert group.children[0].pgid != os.getpgrp()
    started = time.monotonic()
    codes = group.stop(int_timeout_s=INT_S, term_timeout_s=0.5, kill_timeout_s=5.0)
    # the stop is bounded by its timeouts (not a speed figure: the slack is a loaded machine's)
    assert time.monotonic() - started < INT_S + 0.5 + 5.0 + 30.0
    assert codes['polite'] == 0 and group.child('polite').stopped_by == 'SIGINT'
    assert codes['deaf_int'] == -signal.SIGTERM
    assert codes['deaf_all'] == -signal.SIGKILL
    assert group.child('deaf_all').signals_sent == ['SIGINT', 'SIGTERM', 'SIGKILL']
    assert 'SIGINT: clean stop' in (tmp_path / 'logs' / 'polite.log').read_text()
    assert wait_gone(pids.values()) == []  # the grandchild too (group SIGKILL)


def test_stages_stop_in_order(tmp_path):
    """The first stage is gone before the second is signalled (recorder stops last)."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    group = ProcessGroup(tmp_path / 'logs')
    for name in ('recorder', 'sim', 'mpc'):
        group.start(name, child_argv(name, piddir, 'ignore_int' if name == 'sim' else 'plain'))
    wait_for_files(piddir, ['recorder', 'sim', 'mpc'])
    group.stop([['sim', 'mpc'], ['recorder']], int_timeout_s=INT_S, term_timeout_s=1.0)
    assert group.child('recorder').returncode == 0
    assert group.child('sim').returncode == -signal.SIGTERM
    # the recorder got its SIGINT only after the sim had been terminated
    assert group.child('recorder').signals_sent == ['SIGINT']


def dummy_plan(piddir, recorder='recorder', nodes=None, sim='sim_finish'):
    """Return a GraphPlan of dummy children (status file and end note in piddir)."""
    nodes = nodes or {'governor': 'plain', 'mpc': 'plain', 'fine': 'plain'}
    return GraphPlan(
        recorder=ChildCommand('recorder', child_argv('recorder', piddir, recorder)),
        nodes=[ChildCommand(n, child_argv(n, piddir, b)) for n, b in nodes.items()],
        last=ChildCommand('sim', child_argv('sim', piddir, sim)),
        match_topics=('/a', '/b'), status_file=piddir / 'status.json',
        end_note=piddir / 'end-note.json', targets_total=5)


FAST = Timeouts(ready_s=60.0, match_s=60.0, run_s=60.0, brake_s=10.0, int_s=INT_S, term_s=0.5,
                drain_s=1.0)


def supervised(tmp_path, **plan):
    """Run a dummy plan under a Supervisor; return (outcome, lines said, piddir)."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    said = []
    sup = Supervisor(dummy_plan(piddir, **plan), tmp_path / 'logs', timeouts=FAST,
                     say=said.append)
    return sup.run(), said, piddir


def test_supervisor_runs_until_the_sim_finishes_then_stops_the_recorder_last(tmp_path):
    """Recorder ready and matched -> sim started -> sim ends -> controllers, then recorder."""
    outcome, said, piddir = supervised(tmp_path)
    assert outcome.ok and outcome.finished, outcome
    assert outcome.end_event['kind'] == 'FINISHED' and outcome.sim_exit == 0
    assert all(outcome.exits[n] == 0 for n in ('recorder', 'governor', 'mpc', 'fine', 'sim'))
    started = [s.split()[1] for s in said if s.startswith('started')]
    assert started == ['recorder', 'governor', 'mpc', 'fine', 'sim']
    # the recorder was stopped once the controllers were gone, and got no end note
    log = (tmp_path / 'logs' / 'recorder.log').read_text()
    assert 'stopped; governor alive: False' in log, log
    assert not (piddir / 'recorded-note.json').exists()
    # the progress line: sim time, targets reached of the pattern, x real time
    progress = [s for s in said if s.startswith('run: sim time 1.00 s')]
    assert progress and 'targets reached (ref) 2/5' in progress[-1], said
    assert wait_gone(wait_for_files(piddir, ['recorder', 'sim']).values()) == []


def test_progress_line_says_sim_time_targets_and_real_time_factor(tmp_path):
    """x real time counts from the first state seen, not from the sim's process start."""
    plan = dummy_plan(tmp_path)
    sup = Supervisor(plan, tmp_path / 'logs', timeouts=FAST, say=lambda _: None)
    assert 'waiting for the first state' in sup.progress_line()
    now = time.monotonic()
    sup.run_started_at = now - 12.0
    sup._first_state = (now - 10.0, 1.0)
    sup.status = {'sim_time_s': 6.0, 'targets_reached': 3}
    line = sup.progress_line()
    assert line.startswith('run: sim time 6.00 s, targets reached (ref) 3/5, 0.50x real time')
    assert line.endswith('s wall') and float(line.split(', ')[-1].split()[0]) >= 12.0


def test_a_node_failing_early_is_an_error_with_its_name_and_last_lines(tmp_path):
    """A node exiting non-zero before the sim starts ends the run: its name and log tail."""
    outcome, _, piddir = supervised(
        tmp_path, recorder='recorder slow', nodes={'governor': 'plain', 'mpc': 'fail',
                                                   'fine': 'plain'}, sim='plain')
    assert not outcome.ok and not outcome.started
    assert outcome.failed_child == 'mpc' and 'exit 3' in outcome.message
    assert any('simulated failure' in line for line in outcome.failed_tail)
    assert 'sim' not in outcome.exits
    # every child started was stopped and reaped; one stopped before its script got as far as
    # writing its pid file (a loaded machine) has none, so only the written pids are checked
    assert sorted(outcome.exits) == ['fine', 'governor', 'mpc', 'recorder']
    pids = {n: int((piddir / n).read_text()) for n in outcome.exits
            if (piddir / n).is_file() and (piddir / n).read_text()}
    assert {'recorder', 'mpc'} <= set(pids)  # the failing node wrote its own before failing
    assert wait_gone(pids.values()) == []


def test_recorder_not_ready_times_out(tmp_path):
    """A recorder that never writes its status is a clear error, and nothing else starts."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    plan = dummy_plan(piddir, recorder='plain')
    timeouts = Timeouts(ready_s=0.8, match_s=1.0, run_s=1.0, int_s=INT_S, term_s=0.5)
    outcome = Supervisor(plan, tmp_path / 'logs', timeouts=timeouts, say=lambda _: None).run()
    assert not outcome.ok and 'not ready' in outcome.message
    assert outcome.exits == {'recorder': 0}


def test_safe_stop_is_learnt_from_the_exit_status_and_the_aborted_event(tmp_path):
    """The sim exits SAFE_STOP after an ABORTED event: the outcome carries its cause."""
    outcome, _, _ = supervised(tmp_path, sim='sim_safe_stop')
    assert not outcome.ok and outcome.safe_stop and outcome.sim_exit == RunEnd.SAFE_STOP
    assert outcome.message == ('the run ended in a safe stop: no fine_cmd for tick 7 within '
                               '2.0 s (fine silent)')


def test_a_recorder_late_with_the_finished_event_is_waited_for(tmp_path):
    """
    The sim exited FINISHED, so its end event exists: a recorder that takes it 1.5 s late
    (its counts quiet meanwhile, longer than drain_s) is waited for, and gets no end note.
    """
    outcome, _, piddir = supervised(tmp_path, recorder='recorder lag')
    assert outcome.ok and outcome.finished
    assert outcome.end_event is not None and outcome.end_event['kind'] == 'FINISHED'
    assert not (piddir / 'recorded-note.json').exists()


def test_a_killed_sim_leaves_an_end_note_that_the_recorder_records(tmp_path):
    """No end event from a SIGKILLed sim: bringup writes why, before it stops the recorder."""
    outcome, _, piddir = supervised(tmp_path, sim='sim_die')
    assert not outcome.ok and not outcome.safe_stop and outcome.sim_exit == -signal.SIGKILL
    assert 'killed by SIGKILL' in outcome.message
    note = json.loads((piddir / 'recorded-note.json').read_text())
    assert 'killed by SIGKILL' in note['cause'] and 'without an end event' in note['cause']


def test_the_run_ends_with_the_sim_even_if_other_nodes_linger(tmp_path):
    """The sim finished; a governor deaf to SIGINT/SIGTERM is killed, bringup returns."""
    outcome, _, piddir = supervised(
        tmp_path, nodes={'governor': 'ignore_all', 'mpc': 'ignore_int', 'fine': 'plain'})
    assert outcome.ok and outcome.finished
    assert outcome.exits['governor'] == -signal.SIGKILL
    assert outcome.exits['mpc'] == -signal.SIGTERM
    assert outcome.wall_s < 60.0   # bounded (generous: the stop itself takes about 2 s)
    assert wait_gone(wait_for_files(piddir, ['governor', 'mpc']).values()) == []


def test_a_controller_dying_mid_run_is_the_sims_to_handle(tmp_path):
    """fine exits during the run: supervision goes on, the sim's safe stop ends the run."""
    outcome, said, _ = supervised(
        tmp_path, nodes={'governor': 'plain', 'mpc': 'plain', 'fine': 'fail_late'},
        sim='sim_brake_when_fine')
    assert outcome.died == ['fine'] and outcome.safe_stop, outcome
    assert any(s.startswith('fine ended during the run (exit 3)') for s in said), said
    assert '(fine silent)' in outcome.message


def test_a_recorder_lost_mid_run_brakes_the_stages_first(tmp_path):
    """The recording is gone: the governor is stopped first, the sim brakes and ends."""
    outcome, said, _ = supervised(tmp_path, recorder='recorder_die',
                                  sim='sim_brake_when_governor')
    assert not outcome.ok and outcome.recorder_failed and outcome.safe_stop, outcome
    assert outcome.message.startswith('recorder failed (killed by SIGKILL)')
    # the sim's ABORTED event went to a dead recorder: the exit status alone says safe stop
    assert 'the run ended in a safe stop (sim exit 5' in outcome.message, outcome.message
    assert outcome.exits['sim'] == RunEnd.SAFE_STOP
    assert any('stopping governor first' in s for s in said)


@pytest.mark.parametrize('code, end, ok, safe_stop, text', [
    (0, {'kind': 'FINISHED', 'cause': 'done'}, True, False, 'the run finished'),
    (5, {'kind': 'ABORTED', 'cause': 'safe stop: x (mpc silent)'}, False, True,
     'the run ended in a safe stop: x (mpc silent)'),
    (1, {'kind': 'ABORTED', 'cause': 'safe stop: y'}, False, True, 'safe stop: y'),
    (3, {'kind': 'STALLED', 'cause': 'stuck at 4'}, False, False, 'STALLED: stuck at 4'),
    (4, None, False, False, 'sim.max_run_time_s'),
    (6, None, False, False, 'never started'),
    (-9, None, False, False, 'sim killed by SIGKILL without ending the run'),
    (2, None, False, False, 'refused its parameters'),
    (1, None, False, False, 'sim failed (exit 1)'),
    (0, {'kind': 'STALLED', 'cause': 'z'}, False, False, 'STALLED: z'),
])
def test_sim_outcome_from_exit_status_and_end_event(code, end, ok, safe_stop, text):
    """Each RunEnd status and end event gives its own outcome, never one read from a log."""
    outcome = sim_outcome(code, end, 'killed by SIGKILL' if code == -9 else f'exit {code}')
    assert (outcome.ok, outcome.finished, outcome.safe_stop) == (ok, ok, safe_stop)
    assert text in outcome.message


DRIVER = textwrap.dedent("""
    import sys
    from pathlib import Path
    child, piddir = sys.argv[1], Path(sys.argv[2])
    sys.path[:0] = sys.argv[3:]
    from dualstage_bringup import bringup_cli
    from dualstage_bringup.bringup_cli import ChildCommand, GraphPlan

    def cmd(name, behaviour):
        return ChildCommand(name, [sys.executable, child, name, str(piddir), behaviour])

    plan = GraphPlan(recorder=cmd('recorder', 'recorder'),
                     nodes=[cmd('governor', 'ignore_int'), cmd('mpc', 'ignore_all'),
                            cmd('fine', 'plain')],
                     last=cmd('sim', sys.argv[-1]), match_topics=('/a', '/b'),
                     status_file=piddir / 'status.json', end_note=piddir / 'end-note.json')
    timeouts = bringup_cli.Timeouts(ready_s=10, match_s=10, run_s=60, brake_s=10, int_s=0.5,
                                    term_s=0.5, drain_s=1.0)
    outcome = bringup_cli.supervise(plan, piddir.parent / 'logs', timeouts=timeouts)
    print('outcome', outcome.message, flush=True)
    print('exits', outcome.exits, flush=True)
    sys.exit(bringup_cli.EXIT_INTERRUPTED if outcome.interrupted else 1)
""")


def start_driver(tmp_path, sim='sim_brake_when_governor'):
    """Start a bringup-like driver process running a dummy graph; return (proc, piddir)."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    child = tmp_path / 'child.py'
    child.write_text(CHILD)
    proc = subprocess.Popen(
        [sys.executable, '-c', DRIVER, str(child), str(piddir), *SIM_PATHS, sim],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    return proc, piddir


def test_ctrl_c_brakes_through_the_governor_first_and_leaves_no_orphans(tmp_path):
    """SIGINT: the governor goes first, the sim brakes to rest and ends, then the rest."""
    proc, piddir = start_driver(tmp_path)
    try:
        pids = wait_for_files(piddir, ['recorder', 'governor', 'mpc', 'fine', 'sim'])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == bringup_cli.EXIT_INTERRUPTED, out
    assert 'interrupted (SIGINT): the sim braked both stages to rest' in out, out
    assert '(governor silent)' in out
    # governor ignores SIGINT: SIGTERM; the sim ended by itself (SAFE_STOP); mpc needed SIGKILL
    assert "'governor': -15" in out and "'sim': 5" in out and "'mpc': -9" in out, out
    assert wait_gone(pids.values()) == []


def test_ctrl_c_of_a_sim_that_cannot_brake_is_bounded_and_noted(tmp_path):
    """A sim that never ends by itself is stopped after brake_s; the bag gets a note."""
    proc, piddir = start_driver(tmp_path, sim='plain')
    try:
        pids = wait_for_files(piddir, ['recorder', 'governor', 'mpc', 'fine', 'sim'])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == bringup_cli.EXIT_INTERRUPTED, out
    assert 'interrupted (SIGINT); every process stopped' in out, out
    note = json.loads((piddir / 'recorded-note.json').read_text())
    assert 'interrupted (SIGINT)' in note['cause']
    assert wait_gone(pids.values()) == []


def test_sigkill_of_bringup_leaves_no_orphans(tmp_path):
    """Even a SIGKILLed bringup (no cleanup code runs) leaves none: PDEATHSIG SIGTERM."""
    proc, piddir = start_driver(tmp_path, sim='plain')
    try:
        pids = wait_for_files(piddir, ['recorder', 'governor', 'fine', 'sim'])
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    survivors = wait_gone([pids[n] for n in ('recorder', 'governor', 'fine', 'sim')])
    assert survivors == []
    # 'mpc' ignores SIGTERM too: only a supervisor can SIGKILL it; clean it up here
    mpc = int((piddir / 'mpc').read_text()) if (piddir / 'mpc').is_file() else None
    if mpc is not None and alive(mpc):
        os.kill(mpc, signal.SIGKILL)


def test_graph_plan_command_lines(tmp_path):
    """The nodes get the params file, use_sim_time, the pattern, the mode and the run id."""
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run', 'realtime',
                                  run_id='run_a-0123abcd', status_file=tmp_path / 's.json',
                                  end_note=tmp_path / 'n.json',
                                  find=lambda pkg, exe: Path(f'/x/lib/{pkg}/{exe}'))
    by_name = {c.name: c.argv for c in [plan.recorder, *plan.nodes, plan.last]}
    assert list(by_name) == ['recorder', 'governor', 'mpc', 'fine', 'sim']
    assert by_name['governor'][:1] == ['/x/lib/dualstage_governor/governor']
    assert 'pattern_file:="/g.csv"' in by_name['governor']
    for name in ('governor', 'mpc', 'fine', 'sim'):
        argv = by_name[name]
        assert argv[argv.index('--params-file') + 1] == '/p.yaml'
        assert 'run_id:=run_a-0123abcd' in argv
    assert 'use_sim_time:=true' in by_name['mpc']
    assert 'sim.mode:=realtime' in by_name['sim'] and 'use_sim_time:=false' in by_name['sim']
    assert 'pattern_file:="/g.csv"' in by_name['sim'] and 'sim.start_subscribers:=4' in \
        by_name['sim']
    recorder = by_name['recorder']
    assert '--stop-on-finished' not in recorder   # bringup ends the run, on the sim's exit
    assert recorder[recorder.index('--out') + 1] == str(tmp_path / 'run')
    assert recorder[recorder.index('--params') + 1] == '/p.yaml'
    assert recorder[recorder.index('--pattern') + 1] == '/g.csv'
    assert recorder[recorder.index('--run-id') + 1] == 'run_a-0123abcd'
    assert recorder[recorder.index('--status') + 1] == str(tmp_path / 's.json')
    assert recorder[recorder.index('--end-note') + 1] == str(tmp_path / 'n.json')
    assert '--check-commands' not in recorder   # realtime: a late command is a miss, not lost
    assert plan.brake_first == 'governor' and plan.status_file == tmp_path / 's.json'


def test_bringup_refuses_missing_inputs(tmp_path, capsys):
    """A missing params file is a usage error before anything starts."""
    code = bringup_cli.main(['--params', str(tmp_path / 'nope.yaml'), '--out', str(tmp_path)])
    assert code == bringup_cli.EXIT_USAGE
    assert 'no such file' in capsys.readouterr().err


def test_bringup_refuses_an_out_it_cannot_write_before_the_run(tmp_path, capsys):
    """--out is checked before any process starts (here: a file stands where it should be)."""
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    code = bringup_cli.main(['--params', str(ROOT / 'config' / 'default.yaml'),
                             '--pattern', str(ROOT / 'config' / 'patterns' / 'grid.csv'),
                             '--out', str(blocker / 'runs'), '--domain-id', 'auto'])
    assert code == bringup_cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f'--out {blocker / "runs"}: cannot create it' in err, err


def test_plan_passes_any_file_name_unchanged_to_the_nodes(tmp_path):
    """A pattern path with ' #', ': ' or a YAML-looking name reaches the node as that string."""
    import yaml
    odd = tmp_path / 'my run #2: grid true.csv'
    plan = bringup_cli.graph_plan(Path('/p.yaml'), odd, tmp_path / 'run', 'lockstep',
                                  find=lambda pkg, exe: Path('/x/lib') / pkg / exe)
    commands = {c.name: c for c in [*plan.nodes, plan.last]}
    for command in (commands['governor'], commands['sim']):
        (arg,) = [a for a in command.argv if a.startswith('pattern_file:=')]
        assert yaml.safe_load(arg.split(':=', 1)[1]) == str(odd)   # rcl reads it as YAML


def test_lockstep_plan_has_the_recorder_check_the_command_steps(tmp_path):
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run', 'lockstep',
                                  find=lambda pkg, exe: Path('/x/lib') / pkg / exe)
    assert '--check-commands' in plan.recorder.argv


def test_every_recorded_topic_is_matched_before_tick_0():
    # volatile topics: the recorder must be matched on each before the run starts. The
    # controllers' topics are awaited by bringup (PRE_SIM_TOPICS) or graph_cli
    # (EXPECTED_SUBSCRIBERS); the sim's own (state, arrivals) by the sim's start gate
    from dualstage_bringup.graph_cli import EXPECTED_SUBSCRIBERS
    from dualstage_common import topics
    from dualstage_common.start_gate import required_subscribers, SUBSCRIBER_NODES
    assert set(SUBSCRIBER_NODES) == set(topics.TOPIC_TYPES)
    from_sim = {topics.STATE, topics.ARRIVALS}
    assert set(bringup_cli.PRE_SIM_TOPICS) == set(topics.TOPIC_TYPES) - from_sim
    assert set(EXPECTED_SUBSCRIBERS) == set(topics.TOPIC_TYPES) - {topics.STATE}
    from dualstage_sim.config import SimConfig
    awaited = SimConfig().listed_start_nodes[:bringup_cli.STATE_SUBSCRIBERS]
    assert required_subscribers(topics.ARRIVALS, awaited) == ('recorder',)
