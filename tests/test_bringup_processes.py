"""
Bringup's process handling with dummy children (ROS-free): escalation, order, no orphans.

Load: a child's Python SIGINT handler may take a while on a busy machine, so every SIGINT
timeout here is seconds (a prompt child ends at once; only the deaf ones wait it out), and
waits for children are bounded by progress with generous caps, never by their speed.
"""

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

ROOT = Path(__file__).resolve().parent.parent
SIM_PATHS = [str(ROOT / p) for p in ('dualstage_common', 'dualstage_sim', 'dualstage_bag',
                                     'dualstage_bringup')]
pytestmark = pytest.mark.process
INT_S = 3.0      # SIGINT -> SIGTERM: time for a polite child's handler on a loaded machine

# A dummy child: writes its pid to PIDDIR/<name>, then behaves as asked.
CHILD = textwrap.dedent("""
    import os, signal, sys, time
    name, piddir, behaviour = sys.argv[1], sys.argv[2], sys.argv[3]
    if 'ignore_int' in behaviour or 'ignore_all' in behaviour:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if 'ignore_all' in behaviour:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if 'grandchild' in behaviour:
        import subprocess
        grand = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'],
                                 stdin=subprocess.DEVNULL)
        open(os.path.join(piddir, name + '.grandchild'), 'w').write(str(grand.pid))
    open(os.path.join(piddir, name), 'w').write(str(os.getpid()))
    print(name, 'up', flush=True)
    if behaviour.startswith('fail'):
        time.sleep(0.3)
        print(name, 'cannot go on: simulated failure', file=sys.stderr, flush=True)
        sys.exit(3)
    if behaviour.startswith('recorder'):
        print('recorder: ready', flush=True)
        for topic in ('/a', '/b'):
            time.sleep(0.1)
            print(f'recorder: matched {topic} (1 publishers)', flush=True)
        if 'finish' in behaviour:
            while not os.path.exists(os.path.join(piddir, 'sim')):
                time.sleep(0.02)
            time.sleep(0.3)
            print('recorder: run FINISHED', flush=True)
            sys.exit(0)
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


def dummy_plan(piddir, recorder='recorder finish', nodes=None):
    """Return a GraphPlan of dummy children."""
    nodes = nodes or {'governor': 'plain', 'mpc': 'plain', 'fine': 'plain'}
    return GraphPlan(
        recorder=ChildCommand('recorder', child_argv('recorder', piddir, recorder)),
        nodes=[ChildCommand(n, child_argv(n, piddir, b)) for n, b in nodes.items()],
        last=ChildCommand('sim', child_argv('sim', piddir, 'plain')),
        match_topics=('/a', '/b'))


FAST = Timeouts(ready_s=60.0, match_s=60.0, run_s=60.0, int_s=INT_S, term_s=0.5)


def test_supervisor_runs_until_the_recorder_finishes(tmp_path):
    """Recorder ready and matched -> sim started -> recorder exits 0 -> all stopped."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    said = []
    sup = Supervisor(dummy_plan(piddir), tmp_path / 'logs', timeouts=FAST, say=said.append)
    outcome = sup.run()
    assert outcome.ok and outcome.finished, outcome
    assert outcome.exits['recorder'] == 0
    assert all(outcome.exits[n] == 0 for n in ('governor', 'mpc', 'fine', 'sim'))
    started = [s.split()[1] for s in said if s.startswith('started')]
    assert started == ['recorder', 'governor', 'mpc', 'fine', 'sim']
    # the sim was started only after the recorder reported both topics matched
    log = (tmp_path / 'logs' / 'recorder.log').read_text()
    assert 'matched /b' in log
    assert wait_gone(wait_for_files(piddir, ['recorder', 'sim']).values()) == []


def test_a_node_failing_early_is_an_error_with_its_name_and_last_lines(tmp_path):
    """A node exiting non-zero ends the run: its name and the end of its log are reported."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    plan = dummy_plan(piddir, recorder='recorder',
                      nodes={'governor': 'plain', 'mpc': 'fail', 'fine': 'plain'})
    outcome = Supervisor(plan, tmp_path / 'logs', timeouts=FAST, say=lambda _: None).run()
    assert not outcome.ok
    assert outcome.failed_child == 'mpc' and 'exit 3' in outcome.message
    assert any('simulated failure' in line for line in outcome.failed_tail)
    pids = wait_for_files(piddir, ['recorder', 'governor', 'mpc', 'fine'])
    assert wait_gone(pids.values()) == []


def test_recorder_not_ready_times_out(tmp_path):
    """A recorder that never says ready is a clear error, and nothing else is started."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    plan = dummy_plan(piddir, recorder='plain')
    timeouts = Timeouts(ready_s=0.8, match_s=1.0, run_s=1.0, int_s=INT_S, term_s=0.5)
    outcome = Supervisor(plan, tmp_path / 'logs', timeouts=timeouts, say=lambda _: None).run()
    assert not outcome.ok and 'not ready' in outcome.message
    assert outcome.exits == {'recorder': 0}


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
                     last=cmd('sim', 'plain'), match_topics=('/a', '/b'))
    timeouts = bringup_cli.Timeouts(ready_s=10, match_s=10, run_s=60, int_s=0.5, term_s=0.5)
    outcome = bringup_cli.supervise(plan, piddir.parent / 'logs', timeouts=timeouts)
    print('exits', outcome.exits, flush=True)
    sys.exit(bringup_cli.EXIT_INTERRUPTED if outcome.interrupted else 1)
""")


def start_driver(tmp_path):
    """Start a bringup-like driver process running a dummy graph; return (proc, piddir)."""
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    child = tmp_path / 'child.py'
    child.write_text(CHILD)
    proc = subprocess.Popen(
        [sys.executable, '-c', DRIVER, str(child), str(piddir), *SIM_PATHS],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    return proc, piddir


def test_ctrl_c_of_bringup_leaves_no_orphans(tmp_path):
    """SIGINT to the supervising process stops every child, stubborn ones included."""
    proc, piddir = start_driver(tmp_path)
    try:
        pids = wait_for_files(piddir, ['recorder', 'governor', 'mpc', 'fine', 'sim'])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == bringup_cli.EXIT_INTERRUPTED, out
    assert 'interrupted (SIGINT)' in out
    assert "'mpc': -9" in out and "'governor': -15" in out, out
    assert wait_gone(pids.values()) == []


def test_sigkill_of_bringup_leaves_no_orphans(tmp_path):
    """Even a SIGKILLed bringup (no cleanup code runs) leaves none: PDEATHSIG SIGTERM."""
    proc, piddir = start_driver(tmp_path)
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
    """The nodes get the params file, use_sim_time, the pattern and the mode."""
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run', 'realtime',
                                  find=lambda pkg, exe: Path(f'/x/lib/{pkg}/{exe}'))
    by_name = {c.name: c.argv for c in [plan.recorder, *plan.nodes, plan.last]}
    assert list(by_name) == ['recorder', 'governor', 'mpc', 'fine', 'sim']
    assert by_name['governor'][:1] == ['/x/lib/dualstage_governor/governor']
    assert 'pattern_file:=/g.csv' in by_name['governor']
    for name in ('governor', 'mpc', 'fine', 'sim'):
        argv = by_name[name]
        assert argv[argv.index('--params-file') + 1] == '/p.yaml'
    assert 'use_sim_time:=true' in by_name['mpc']
    assert 'sim.mode:=realtime' in by_name['sim'] and 'use_sim_time:=false' in by_name['sim']
    assert 'pattern_file:=/g.csv' in by_name['sim'] and 'sim.start_subscribers:=4' in \
        by_name['sim']
    assert '--stop-on-finished' in by_name['recorder']
    recorder = by_name['recorder']
    assert recorder[recorder.index('--out') + 1] == str(tmp_path / 'run')
    assert recorder[recorder.index('--params') + 1] == '/p.yaml'
    assert recorder[recorder.index('--pattern') + 1] == '/g.csv'


def test_bringup_refuses_missing_inputs(tmp_path, capsys):
    """A missing params file is a usage error before anything starts."""
    code = bringup_cli.main(['--params', str(tmp_path / 'nope.yaml'), '--out', str(tmp_path)])
    assert code == bringup_cli.EXIT_USAGE
    assert 'no such file' in capsys.readouterr().err


def test_nodes_all_gone_without_the_end_event_is_an_error(tmp_path, monkeypatch):
    """Every node exiting 0 while the recorder waits for FINISHED ends the run as failed."""
    monkeypatch.setattr(bringup_cli, 'NODES_GONE_GRACE_S', 0.3)
    piddir = tmp_path / 'pids'
    piddir.mkdir()
    quick = [sys.executable, '-c', 'print("done")']
    plan = dummy_plan(piddir, recorder='recorder', nodes={'mpc': 'plain'})
    plan.nodes = [ChildCommand('mpc', quick)]
    plan.last = ChildCommand('sim', quick)
    plan.match_topics = ()
    outcome = Supervisor(plan, tmp_path / 'logs', timeouts=FAST, say=lambda _: None).run()
    assert not outcome.ok and 'saw no FINISHED' in outcome.message, outcome
    assert outcome.exits['recorder'] == 0  # stopped by SIGINT, cleanly
