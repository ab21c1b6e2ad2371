"""
Faults in the multi-process graph: a node process SIGKILLed mid-run, the recorder SIGKILLed.

The run must end in the documented safe state with a readable recording (README, "What
happens when").
"""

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

# Kill at the state of this tick: 1.5 s into the irregular pattern (3.85 s long), both stages
# moving; by progress, not by wall time (the graph's speed depends on the machine's load).
KILL_TICK = 1500
STARTED_RE = re.compile(r'^bringup: started (\w+) \(pid (\d+)\)')


class Bringup:
    """A bringup process whose children's pids are read from its output as it goes."""

    def __init__(self, out: Path) -> None:
        cmd = [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params', str(PARAMS),
               '--pattern', str(PATTERN), '--out', str(out), '--bag', 'run', '--timeout',
               '300']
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

    def wait_started(self, name: str, timeout_s: float = 180.0) -> int:
        deadline = time.monotonic() + timeout_s
        while name not in self.pids:
            assert time.monotonic() < deadline, f'{name} not started:\n' + '\n'.join(self.lines)
            assert self.proc.poll() is None, '\n'.join(self.lines)
            time.sleep(0.05)
        return self.pids[name]

    @classmethod
    def running(cls, out: Path) -> 'Bringup':
        """Start a bringup and return once every child is up and the sim has started."""
        run = cls(out)
        for name in ('recorder', 'governor', 'mpc', 'fine', 'sim'):
            run.wait_started(name)
        run.wait_sim_running(out)
        return run

    def wait_sim_running(self, out: Path, timeout_s: float = 180.0) -> None:
        """Wait until the sim logged its start (all its listeners matched)."""
        sim_log = out / 'logs' / 'sim.log'
        deadline = time.monotonic() + timeout_s
        while 'starting in' not in (sim_log.read_text() if sim_log.is_file() else ''):
            assert time.monotonic() < deadline and self.proc.poll() is None, \
                '\n'.join(self.lines)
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

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from dualstage_common import topics
        from dualstage_common.ros_support import qos_for
        from dualstage_msgs.msg import StageState
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('state_probe', context=self.context)
        self.arrivals: dict[int, float] = {}
        self.node.create_subscription(
            StageState, topics.STATE,
            lambda m: self.arrivals.setdefault(int(m.step), time.monotonic()),
            qos_for(topics.STATE))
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


def decoded(out: Path):
    from dualstage_bag import bag_reader
    report = bag_reader.ReadReport()
    msgs = [(d.topic, d.message) for d in bag_reader.decode(out / 'run', report=report)]
    return msgs, report


def test_mpc_process_killed_ends_in_a_recorded_safe_stop(tmp_path):
    from dualstage_common import topics
    from dualstage_sim.recording import state_limit_ratios
    from dualstage_sim.scenario import Scenario
    out = tmp_path / 'out'
    run = Bringup.running(out)
    probe = StateProbe()
    try:
        probe.wait_tick(KILL_TICK, run)    # both stages moving, the run far from its end
        os.kill(run.pids['mpc'], signal.SIGKILL)
        code = run.finish()
    finally:
        probe.close()
    text = '\n'.join(run.lines)
    assert code == 1, text
    assert 'mpc died (killed by SIGKILL)' in text or 'mpc died' in text, text
    assert re.search(r'the run ended in a safe stop: no coarse_cmd for step \d+ within '
                     r'[\d.]+ s \(mpc silent\)', text), text
    # the recording is complete (clean close), holds the fault and the report ran on it
    msgs, report = decoded(out)
    assert report.complete
    events = [m for t, m in msgs if t == topics.EVENTS]
    halted = [e for e in events if e.kind == 5]
    aborted = [e for e in events if e.kind == 6]
    assert len(halted) == 1 and len(aborted) == 1 and 'mpc silent' in aborted[0].cause
    states = [m for t, m in msgs if t == topics.STATE]
    fault_steps = [s.step for s in states if s.fault == 1]
    assert fault_steps and max(fault_steps) == max(s.step for s in states)
    plant = Scenario.from_yaml(PARAMS).plant
    ratios = state_limit_ratios(plant, [(t, m) for t, m in msgs if t != topics.STATE
                                        or m.fault == 1])
    assert all(v <= 1.0 for v in ratios.values()), ratios
    last = max(states, key=lambda s: s.step)
    assert abs(last.coarse_vel_x_mps) <= 1e-6 and abs(last.coarse_vel_y_mps) <= 1e-6
    assert (out / 'metrics.json').is_file()


def test_recorder_sigkilled_in_the_graph_keeps_everything_it_had_flushed(tmp_path):
    # What was durable before the kill (metadata.yaml, rewritten at each flush, says how many
    # messages) reads back as a gap-free prefix. How much a kill loses in wall time (at most
    # FLUSH_PERIOD_S + TIMER_PERIOD_S of traffic) is the machine's speed: bench/recorder.py.
    from dualstage_common import topics
    from paced_publisher import durable_count
    out = tmp_path / 'out'
    # the probe joins once the run is on: the sim starts when the graph's own subscribers
    # (recorder included) listen, and must not count the probe as one of them
    run = Bringup.running(out)
    probe = StateProbe()
    try:
        probe.wait_tick(KILL_TICK, run)
        durable = durable_count(out / 'run')
        os.kill(run.pids['recorder'], signal.SIGKILL)
        code = run.finish()
    finally:
        probe.close()
    text = '\n'.join(run.lines)
    assert code == 1 and 'recorder failed (killed by SIGKILL)' in text, text
    msgs, report = decoded(out)
    assert not report.complete
    # a prefix, nothing missing inside (a state the sim re-sent is recorded twice)
    steps = sorted({int(m.step) for t, m in msgs if t == topics.STATE})
    assert steps and steps == list(range(len(steps)))
    assert durable > 0 and len(msgs) >= durable
