"""Realtime timing record (tick statistics, CPU per process) and bringup's compositions."""

import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from dualstage_common import scheduling as sched
from dualstage_bringup import bringup_cli, graph_cli
from dualstage_bringup.process_group import ProcessGroup
from dualstage_sim.tick_stats import interval_stats_ms, tick_report

ROOT = Path(__file__).resolve().parent.parent


def test_interval_stats_are_in_ms_and_ordered():
    values = np.array([1e-3] * 98 + [2e-3, 10e-3])
    s = interval_stats_ms(values)
    assert s['count'] == 100
    assert s['p50_ms'] == pytest.approx(1.0)
    assert s['max_ms'] == pytest.approx(10.0) and s['min_ms'] == pytest.approx(1.0)
    assert s['p50_ms'] <= s['p99_ms'] <= s['max_ms']
    assert s['mean_ms'] == pytest.approx(1e3 * values.mean())


def test_interval_stats_of_nothing_are_none():
    s = interval_stats_ms([])
    assert s['count'] == 0 and s['p50_ms'] is None and s['max_ms'] is None


def test_tick_report_counts_deadlines_of_every_tick_and_period():
    tf, nf = 1e-3, 25
    times = np.arange(101) * tf  # ticks 0..100
    times[50] += 0.4e-3         # one late tick: periods 1.4 ms and 0.6 ms around it
    r = tick_report(times, tf, nf, misses_fine=2, misses_coarse=1, overruns=0,
                    fine_round_trip_s=[0.3e-3, 0.5e-3], fine_miss_ticks=[26, 51])
    assert r['ticks'] == 101 and r['fine_deadlines'] == 101
    assert r['coarse_deadlines'] == 4  # ticks 25, 50, 75, 100
    assert r['deadline_misses_fine_pct'] == pytest.approx(100 * 2 / 101)
    assert r['deadline_misses_coarse_pct'] == pytest.approx(25.0)
    assert r['tick_period']['count'] == 100
    assert r['tick_period']['max_ms'] == pytest.approx(1.4)
    assert r['tick_period']['min_ms'] == pytest.approx(0.6)
    assert r['fine_round_trip']['max_ms'] == pytest.approx(0.5)
    assert r['wall_s'] == pytest.approx(0.1)
    assert r['fine_misses_by_tick_in_period'] == [0, 2] + [0] * 23
    assert r['cpu_s'] > 0
    json.dumps(r)  # serialisable


@pytest.mark.process
def test_child_cpu_time_is_read_and_kept_after_exit(tmp_path):
    if not os.path.exists('/proc/self/stat'):
        pytest.skip('no /proc')
    group = ProcessGroup(tmp_path)
    # burns 0.3 s of CPU, then waits (for the stop's SIGINT) so that the reading below sees
    # the child alive however slowly this process gets the CPU
    burn = 'import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n' \
           'time.sleep(60)\n'
    child = group.start('burn', [sys.executable, '-c', burn])
    while child.popen.poll() is None and (child.read_cpu_s() or 0.0) < 0.25:
        pass
    assert child.cpu_s >= 0.25
    group.stop([['burn']], int_timeout_s=10.0)
    assert child.cpu_s >= 0.25  # still there after the exit


@pytest.mark.process
def test_child_gets_the_niceness_asked_for(tmp_path):
    group = ProcessGroup(tmp_path)
    child = group.start('nice', [sys.executable, '-c',
                                 'import os; print(os.getpriority(os.PRIO_PROCESS, 0))'],
                        nice=5)
    child.popen.wait(10)
    assert child.tail(1) == ['5']


def fake_find(pkg, exe):
    return Path(f'/x/lib/{pkg}/{exe}')


def test_composed_all_plan_runs_four_nodes_in_one_graph_process(tmp_path):
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run',
                                  'realtime', composed='all', tick_log=tmp_path / 't.json',
                                  nice=-5, clock_period_ticks=25, find=fake_find)
    assert plan.nodes == [] and plan.match_topics == ()
    assert plan.last.name == 'graph' and plan.last.nice == -5
    argv = plan.last.argv
    assert argv[0] == '/x/lib/dualstage_bringup/graph' and '--nodes' not in argv
    assert f'tick_log_file:="{tmp_path / "t.json"}"' in argv
    assert 'sim.clock_period_ticks:=25' in argv and 'sim.mode:=realtime' in argv


def test_composed_split_plan_keeps_the_1khz_loop_apart(tmp_path):
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run',
                                  'realtime', composed='split', nice=-3, find=fake_find)
    (slow,) = plan.nodes
    assert slow.argv[slow.argv.index('--nodes') + 1] == 'governor,mpc' and slow.nice == 0
    fast = plan.last
    assert fast.argv[fast.argv.index('--nodes') + 1] == 'fine,sim' and fast.nice == -3
    assert 'pattern_file:="/g.csv"' in slow.argv and 'pattern_file:="/g.csv"' in fast.argv
    assert bringup_cli.topics.FINE_CMD not in plan.match_topics


def test_default_plan_puts_nice_only_on_fine_and_sim(tmp_path):
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run',
                                  'realtime', nice=-2, find=fake_find)
    nice = {c.name: c.nice for c in [plan.recorder, *plan.nodes, plan.last]}
    assert nice == {'recorder': 0, 'governor': 0, 'mpc': 0, 'fine': -2, 'sim': -2}
    assert not any('clock_period_ticks' in a for a in plan.last.argv)


def test_rt_priority_goes_to_the_loop_processes_and_below_to_the_controllers(tmp_path):
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run',
                                  'realtime', rt_priority=20, find=fake_find)
    rt = {c.name: c.rt_priority for c in [plan.recorder, *plan.nodes, plan.last]}
    assert rt == {'recorder': 0, 'governor': 10, 'mpc': 10, 'fine': 20, 'sim': 20}
    plan = bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run',
                                  'realtime', composed='split', rt_priority=5, find=fake_find)
    assert [plan.nodes[0].rt_priority, plan.last.rt_priority] == [1, 5]


@pytest.mark.process
def test_supervisor_passes_the_rt_priority_in_the_child_environment(tmp_path):
    code = f'import os; print(os.environ.get({sched.RT_PRIORITY_ENV!r}, "none"))'

    def cmd(name, rt):
        return bringup_cli.ChildCommand(name, [sys.executable, '-c', code], rt_priority=rt)
    plan = bringup_cli.GraphPlan(recorder=cmd('recorder', 0), nodes=[cmd('fine', 7)],
                                 last=cmd('sim', 0), match_topics=())
    sup = bringup_cli.Supervisor(plan, tmp_path)
    for command in (plan.recorder, *plan.nodes, plan.last):
        sup._start(command)
    for child in sup.group.children:
        child.popen.wait(20)
    assert [c.tail(1) for c in sup.group.children] == [['none'], ['7'], ['none']]


def test_rt_priority_from_env_is_clamped_and_tolerant():
    env = sched.RT_PRIORITY_ENV
    assert sched.rt_priority_from_env({}) == 0
    assert sched.rt_priority_from_env({env: '20'}) == 20
    assert sched.rt_priority_from_env({env: '500'}) == 99
    assert sched.rt_priority_from_env({env: '-3'}) == 0
    assert sched.rt_priority_from_env({env: 'fast'}) == 0
    assert sched.set_fifo_priority(0) == []


def test_unknown_composition_is_refused(tmp_path):
    with pytest.raises(ValueError):
        bringup_cli.graph_plan(Path('/p.yaml'), Path('/g.csv'), tmp_path / 'run', 'realtime',
                               composed='some', find=fake_find)


def test_graph_node_list_is_checked():
    assert graph_cli.parse_nodes('fine,sim') == ['fine', 'sim']
    for bad in ('', 'fine,fine', 'fine,plotter'):
        with pytest.raises(ValueError):
            graph_cli.parse_nodes(bad)


def assert_sane_tick_and_cpu_reports(proc, out: Path, composed: str) -> None:
    """
    Check the tick report and the CPU report of the realtime bringup run in out/run.

    The structure of the reports, not the machine's speed: no bound on misses or periods.
    A realtime run on a busy machine may break a limit (late commands, exit 1): bringup says so
    truthfully; the reports must be sane either way.
    """
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    ticks = json.loads((out / 'bag.ticks.json').read_text())
    assert ticks['status'] == 'finished'
    assert ticks['ticks'] > 1000 and ticks['fine_deadlines'] == ticks['ticks']
    period = ticks['tick_period']
    assert period['count'] == ticks['ticks'] - 1
    assert 0 < period['min_ms'] <= period['p50_ms'] <= period['p99_ms'] <= period['max_ms']
    assert 0 <= ticks['deadline_misses_fine'] <= ticks['fine_deadlines']
    assert 0 <= ticks['deadline_misses_coarse'] <= ticks['coarse_deadlines']
    assert ticks['fine_round_trip']['count'] > 0 and ticks['cpu_run_s'] > 0
    cpu = json.loads((out / 'bag.cpu.json').read_text())
    expected = {'none': {'recorder', 'governor', 'mpc', 'fine', 'sim'},
                'split': {'recorder', 'governor_mpc', 'fine_sim'}}[composed]
    assert set(cpu['processes']) == expected
    for name, row in cpu['processes'].items():
        assert row['cpu_s'] > 0, name
        if row['cpu_run_s'] is not None:
            assert 0 <= row['cpu_run_s'] <= row['cpu_s'], name
    assert 'CPU s per process' in proc.stdout


@pytest.mark.ros
@pytest.mark.slow
def test_short_realtime_split_run_writes_sane_tick_and_cpu_reports(tmp_path):
    # Watchdogs a loaded machine cannot trip (graph_harness.LOADED_MACHINE_WATCHDOGS). The
    # same reports of a process per node (composed none) are checked on the realtime run of
    # tests/test_bringup_graph.py, which also checks its verdict: one realtime run fewer.
    from graph_harness import LOADED_MACHINE_WATCHDOGS, params_file
    params = params_file(tmp_path / 'params.yaml', **LOADED_MACHINE_WATCHDOGS)
    out = tmp_path / 'out'
    cmd = [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params',
           str(params), '--pattern',
           str(ROOT / 'config' / 'patterns' / 'irregular.csv'), '--out', str(out), '--name',
           'run', '--mode', 'realtime', '--timeout', '300', '--no-report',
           '--composed', 'split']
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert_sane_tick_and_cpu_reports(proc, out / 'run', 'split')
