"""
Faults in the multi-process graph: a node process SIGKILLed mid-run, the recorder SIGKILLed.

The run must end in the documented safe state with a readable recording (docs/operations.md, "What
happens when").
"""

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'default.yaml'
PATTERN = ROOT / 'config' / 'patterns' / 'irregular.csv'
pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.process]

# Kill at the state of this tick: 0.3 s into the irregular pattern (2,325 ticks), both stages
# moving on both axes (simulate: coarse 0.17 and -0.07 m/s, fine 0.10 and -0.06 m/s, the fine
# stage 3 and 2 mm off its centre) and the run far from its end; by progress, not by wall time
# (the graph's speed depends on the machine's load). Tick 1500 did the same with 1,200 more
# lockstep ticks of five processes before the fault (issue 17.4: suite time).
KILL_TICK = 300
# The faults whose tests read only the recording, the logs and the exit status skip the
# report (plots and metrics of a run cut short: ~3 s of CPU each that nothing here reads;
# --no-report changes neither the exit status of a failed run nor anything before it). The
# mpc kill and the foreign-messages run keep it without its plots (another ~3 s of CPU; the
# verdict reads only metrics.json): they check its metrics or its verdict. The plots of a
# bringup run are checked in tests/test_bringup_graph.py (lockstep).
NO_REPORT = '--no-report'
NO_PLOTS = '--no-plots'
STARTED_RE = re.compile(r'^bringup: started (\w+) \(pid (\d+)\)')
DOMAIN_RE = re.compile(r' on ROS_DOMAIN_ID (\d+), run id ')


class Bringup:
    """A bringup process whose children's pids are read from its output as it goes."""

    def __init__(self, out: Path, *extra: str, pattern: Path = PATTERN,
                 params: Path = PARAMS) -> None:
        cmd = [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params', str(params),
               '--pattern', str(pattern), '--out', str(out), '--name', 'run', '--timeout',
               '300', *extra]   # on the test run's own domain (conftest)
        self.folder = out / 'run'
        self.domain_id: int | None = None
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=ROOT)
        self.pids: dict[str, int] = {}
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))
            match = STARTED_RE.match(line)
            if match:
                self.pids[match.group(1)] = int(match.group(2))
            match = DOMAIN_RE.search(line)
            if match:
                self.domain_id = int(match.group(1))

    @property
    def text(self) -> str:
        return '\n'.join(self.lines)

    def wait_started(self, name: str, timeout_s: float = 180.0) -> int:
        deadline = time.monotonic() + timeout_s
        while name not in self.pids:
            assert time.monotonic() < deadline, f'{name} not started:\n' + self.text
            assert self.proc.poll() is None, self.text
            time.sleep(0.05)
        return self.pids[name]

    @classmethod
    def running(cls, out: Path, *extra: str, pattern: Path = PATTERN,
                params: Path = PARAMS) -> 'Bringup':
        """Start a bringup and return once every child is up and the sim has started."""
        run = cls(out, *extra, pattern=pattern, params=params)
        for name in ('recorder', 'governor', 'mpc', 'fine', 'sim'):
            run.wait_started(name)
        run.wait_sim_running()
        return run

    def wait_sim_running(self, timeout_s: float = 180.0) -> None:
        """Wait until the recorder's status shows a state of the run (the sim has started)."""
        status = self.folder / 'recorder.status.json'
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if json.loads(status.read_text()).get('sim_time_s') is not None:
                    return
            except (OSError, ValueError):
                pass
            assert time.monotonic() < deadline and self.proc.poll() is None, self.text
            time.sleep(0.05)

    def finish(self, timeout_s: float = 300.0) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        self.reader.join(timeout=5)
        return code


class StateProbe:
    """Receive /dualstage/state in this process; remember when each tick arrived (wall)."""

    def __init__(self, run: 'Bringup') -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from dualstage_common import topics
        from dualstage_common.ros_support import qos_for
        from dualstage_msgs.msg import StageState
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=run.domain_id)   # the run's domain
        self.node = rclpy.create_node('state_probe', context=self.context)
        self.arrivals: dict[int, float] = {}
        self.last = None   # the newest state received

        def on_state(msg):
            self.arrivals.setdefault(int(msg.step), time.monotonic())
            if self.last is None or msg.step >= self.last.step:
                self.last = msg

        self.node.create_subscription(StageState, topics.STATE, on_state, qos_for(topics.STATE))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.05)

    def wait_tick(self, tick: int, run: 'Bringup', timeout_s: float = 180.0) -> None:
        """Wait until the state of `tick` arrived (the run's progress, whatever its speed)."""
        deadline = time.monotonic() + timeout_s
        while max(self.arrivals, default=-1) < tick:
            assert time.monotonic() < deadline and run.proc.poll() is None, \
                '\n'.join(run.lines)
            time.sleep(0.005)

    def close(self) -> None:
        self.stop = True
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def decoded(run: Bringup):
    from dualstage_bag import bag_reader
    report = bag_reader.ReadReport()
    msgs = [(d.topic, d.message) for d in bag_reader.decode(run.folder / 'bag', report=report)]
    return msgs, report


def last_state_at_rest(msgs) -> bool:
    """Return True if the last recorded state has both coarse axes at rest."""
    from dualstage_common import topics
    last = max((m for t, m in msgs if t == topics.STATE), key=lambda s: s.step)
    return abs(last.coarse_vel_x_mps) <= 1e-6 and abs(last.coarse_vel_y_mps) <= 1e-6


def test_mpc_process_killed_ends_in_a_recorded_safe_stop(tmp_path):
    from dualstage_common import topics
    from dualstage_sim.recording import state_limit_ratios
    from dualstage_sim.scenario import Scenario
    run = Bringup.running(tmp_path / 'out', NO_PLOTS)
    probe = StateProbe(run)
    try:
        probe.wait_tick(KILL_TICK, run)    # both stages moving, the run far from its end
        os.kill(run.pids['mpc'], signal.SIGKILL)
        code = run.finish()
    finally:
        probe.close()
    text = run.text
    assert code == 1, text
    assert 'mpc died (killed by SIGKILL)' in text, text
    # The sim names the mpc (its coarse_cmd missing at a period start) or, when the kill lands
    # after the period's torque reached the sim but not the fine node (one publish, two
    # readers), the fine command the fine node cannot compute without that torque: both are
    # the design's safe stop, the coarse stage braked (which one depends on the kill instant)
    assert re.search(r'the run ended in a safe stop: no (coarse_cmd for step|fine_cmd for '
                     r'tick) \d+ within [\d.]+ s \((mpc|fine) silent\)', text), text
    assert re.search(r'^bringup: FAILED: the run ended in a safe stop', text, re.M), text
    # the recording is complete (clean close), holds the fault and the report ran on it
    msgs, report = decoded(run)
    assert report.complete
    events = [m for t, m in msgs if t == topics.EVENTS]
    halted = [e for e in events if e.kind == 5]
    aborted = [e for e in events if e.kind == 6]
    assert len(halted) == 1 and len(aborted) == 1 and (
        'mpc silent' in aborted[0].cause or 'fine silent' in aborted[0].cause)
    states = [m for t, m in msgs if t == topics.STATE]
    fault_steps = [s.step for s in states if s.fault in (1, 2)]
    assert fault_steps and max(fault_steps) == max(s.step for s in states)
    plant = Scenario.from_yaml(PARAMS).plant
    ratios = state_limit_ratios(plant, [(t, m) for t, m in msgs if t != topics.STATE
                                        or m.fault != 0])
    assert all(v <= 1.0 for v in ratios.values()), ratios
    assert last_state_at_rest(msgs)
    assert (run.folder / 'metrics.json').is_file()
    outcome = json.loads((run.folder / 'run.json').read_text())
    assert outcome['exit_status'] == 1 and outcome['end_event']['kind'] == 'ABORTED'


def test_recorder_sigkilled_in_the_graph_keeps_everything_it_had_flushed(tmp_path):
    # What was durable before the kill (metadata.yaml, rewritten at each flush, says how many
    # messages) reads back as a gap-free prefix. How much a kill loses in wall time (at most
    # FLUSH_PERIOD_S + TIMER_PERIOD_S of traffic) is the machine's speed: bench/recorder.py.
    from dualstage_common import topics
    from paced_publisher import durable_count, wait_durable
    # the probe joins once the run is on: the sim starts when the graph's own subscribers
    # (recorder included) listen, and must not count the probe as one of them
    run = Bringup.running(tmp_path / 'out', NO_REPORT)
    probe = StateProbe(run)
    try:
        probe.wait_tick(KILL_TICK, run)
        # and until the recorder has flushed once (it does every 0.5 s of wall time): by
        # progress, so that what is checked below is never an empty prefix
        wait_durable(run.folder / 'bag', 1, run.proc)
        durable = durable_count(run.folder / 'bag')
        os.kill(run.pids['recorder'], signal.SIGKILL)
        code = run.finish()
    finally:
        probe.close()
    text = run.text
    assert code == 1 and 'recorder failed (killed by SIGKILL)' in text, text
    # the stages were brought to rest before the graph went down (the governor first): seen
    # by the probe, since the recording is gone (the sim's exit status says SAFE_STOP)
    assert 'stopping governor first: the sim brakes both stages to rest' in text, text
    # The sim names the governor (its coarse_ref missing at a period start) or, when the stop
    # lands between two ref samples of a period (the governor spreads them over the period),
    # the fine command the fine node cannot compute without its sample (docs/operations.md, What happens
    # when: lost ref samples). Which one depends on where the stop lands, i.e. on the
    # machine's speed; both are the design's safe stop and end with both stages at rest.
    assert probe.last.fault in (3, 2) and abs(probe.last.coarse_vel_x_mps) <= 1e-6 and \
        abs(probe.last.coarse_vel_y_mps) <= 1e-6, probe.last
    # bringup reindexed the cut bag: every reader opens it; the cut file is kept
    assert 'reindexed' in text, text
    mcap = run.folder / 'bag' / 'bag_0.mcap'
    assert (mcap.parent / (mcap.name + '.truncated')).is_file()
    from rosbags.highlevel import AnyReader
    with AnyReader([run.folder / 'bag']) as reader:
        assert sum(1 for _ in reader.messages()) > 0
    msgs, report = decoded(run)
    assert report.complete
    # a prefix, nothing missing inside (a state the sim re-sent is recorded twice)
    steps = sorted({int(m.step) for t, m in msgs if t == topics.STATE})
    assert steps and steps == list(range(len(steps)))
    # what metadata.yaml called durable before the kill survived it (and the reindex)
    assert durable > 0 and len(msgs) >= durable


def test_a_killed_sim_leaves_a_bag_ending_with_an_event_saying_so(tmp_path):
    from dualstage_common import topics
    run = Bringup.running(tmp_path / 'out', NO_REPORT)
    probe = StateProbe(run)
    try:
        probe.wait_tick(KILL_TICK, run)
        os.kill(run.pids['sim'], signal.SIGKILL)
        code = run.finish()
    finally:
        probe.close()
    text = run.text
    assert code == 1, text
    assert 'sim killed by SIGKILL without ending the run (no safe stop)' in text, text
    msgs, report = decoded(run)
    assert report.complete
    last_topic, last = msgs[-1]   # the bag's last message (log-time order) says so
    assert last_topic == topics.EVENTS and last.kind == 6, last
    assert 'killed by SIGKILL' in last.cause


def test_ctrl_c_brings_the_stages_to_rest_before_the_graph_goes_down(tmp_path):
    from dualstage_common import topics
    run = Bringup.running(tmp_path / 'out', NO_REPORT)
    probe = StateProbe(run)
    try:
        probe.wait_tick(KILL_TICK, run)    # both stages moving
        run.proc.send_signal(signal.SIGINT)
        code = run.finish()
    finally:
        probe.close()
    text = run.text
    assert code == 130, text
    assert 'interrupted (SIGINT): the sim braked both stages to rest' in text, text
    msgs, report = decoded(run)
    assert report.complete
    events = [m for t, m in msgs if t == topics.EVENTS]
    assert any(e.kind == 5 and e.cause.startswith('SIGINT') for e in events), events[-3:]
    # governor silent, or fine silent when the stop lands between two ref samples of a period
    # (see the recorder test above): both are the design's safe stop
    assert events[-1].kind == 6 and ('governor silent' in events[-1].cause
                                     or 'fine silent' in events[-1].cause), events[-1]
    assert last_state_at_rest(msgs)
    # no FATAL from a node's callback on a shut-down context, in any log
    for log in (run.folder / 'logs').glob('*.log'):
        assert 'context is invalid' not in log.read_text(), log


def test_one_graph_per_domain_and_foreign_messages_ignored(tmp_path):
    """
    A second bringup on the domain is refused (domain, remedy); messages of another run id
    injected into the running graph are counted and ignored: the run is unharmed.

    The second bringup's start-up and the injected flood load the machine while the graph
    runs: on two busy cores a period's refs once came 0.5 s (fine_pid.ref_timeout_s, wall)
    late, the fine node took the governor for gone and held its reference for the rest of the
    run. The graph here gets the lockstep timeouts of a loaded machine
    (graph_harness.LOADED_MACHINE_LOCKSTEP): what it tests is the refusal and the foreign
    messages, not the timeouts (tests/test_graph_faults.py tests those).

    The irregular pattern (2,325 ticks; the grid's 9,000 cost ~70 s of CPU more, issue 17.4),
    with the work that does not need the sim done while the graph starts, so that the run
    outlasts it on any machine: the second bringup is started as soon as the first holds the
    domain (it holds it until it exits, after the run); the rogue node joins the domain then
    and sends its states as soon as the four state subscribers (governor, mpc, fine,
    recorder) are matched, whether or not the sim has published tick 0 (each node filters by
    run id whatever the phase of the run); its fine commands go once the sim's subscription is
    matched (about tick 0; 0.6 s of sending against the run's 2,325 lockstep ticks). Its
    fine_cmd publisher is created only after the sim is started: bringup starts the sim when
    the recorder sees a publisher on every controller topic, fine_cmd included, and a rogue
    one must not stand in for the fine node.

    The rogue publishers keep all 300 messages until every reader acknowledged them (history
    depth 300, then wait_for_all_acked): with the topics' own depth (100) a recorder slowed by
    two busy cores lost 11 of the 300 states at the writer, and the counts are exact.
    """
    import rclpy
    from rclpy.duration import Duration
    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import FineCommand, StageState
    from graph_harness import LOADED_MACHINE_LOCKSTEP, params_file

    def all_kept(topic):
        qos = qos_for(topic)
        qos.depth = 300
        return qos

    params = params_file(tmp_path / 'params.yaml', base=PARAMS, **LOADED_MACHINE_LOCKSTEP)
    run = Bringup(tmp_path / 'a', NO_PLOTS, params=params)
    deadline = time.monotonic() + 180
    while run.domain_id is None:   # printed once the run holds the domain
        assert time.monotonic() < deadline and run.proc.poll() is None, run.text
        time.sleep(0.05)
    domain = run.domain_id
    second = subprocess.Popen(
        [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params', str(PARAMS),
         '--pattern', str(PATTERN), '--out', str(tmp_path / 'b'), '--domain-id',
         str(domain)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    rogue = None
    try:
        rogue = rclpy.create_node('rogue', context=context)
        states = rogue.create_publisher(StageState, topics.STATE, all_kept(topics.STATE))
        deadline = time.monotonic() + 120
        # matched by governor, mpc, fine and the recorder
        while states.get_subscription_count() < 4 and time.monotonic() < deadline:
            assert run.proc.poll() is None, run.text
            time.sleep(0.05)
        for i in range(300):
            states.publish(StageState(run_id='another-run', step=i, coarse_pos_x_m=0.3,
                                      fault=StageState.FAULT_COARSE_CMD))
            time.sleep(0.002)
        assert states.wait_for_all_acked(Duration(seconds=60)), 'states not acknowledged'
        run.wait_started('sim')
        cmds = rogue.create_publisher(FineCommand, topics.FINE_CMD, all_kept(topics.FINE_CMD))
        deadline = time.monotonic() + 60
        # matched by the sim and the recorder
        while cmds.get_subscription_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        for i in range(300):
            cmds.publish(FineCommand(run_id='another-run', step=i, u_x_m=0.01))
            time.sleep(0.002)
        assert cmds.wait_for_all_acked(Duration(seconds=60)), 'fine commands not acknowledged'
        _, second_err = second.communicate(timeout=120)
        code = run.finish(timeout_s=300)
    finally:
        if second.poll() is None:
            second.kill()
            second.wait()
        if rogue is not None:
            rogue.destroy_node()
        rclpy.try_shutdown(context=context)
    assert second.returncode == 4, second_err
    assert f'ROS_DOMAIN_ID {domain} is taken by another bringup' in second_err or \
        f'ROS_DOMAIN_ID {domain} already has a dualstage graph' in second_err, second_err
    assert '--domain-id auto' in second_err and not (tmp_path / 'b').exists()
    assert code == 0, run.text
    counts = json.loads((run.folder / 'bag.counts.json').read_text())
    assert counts['topics'][topics.STATE]['foreign'] == 300
    assert counts['topics'][topics.FINE_CMD]['foreign'] == 300
    for name in ('governor', 'mpc', 'fine', 'sim'):   # each saw them, and said so once
        log = (run.folder / 'logs' / f'{name}.log').read_text()
        assert log.count("ignoring messages of run 'another-run'") == 1, (name, log[-2000:])
