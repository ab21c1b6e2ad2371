"""Multi-process bringup of the real graph: lockstep meets every limit, realtime reports misses."""

import json
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.process]


def bringup(tmp_path, mode, pattern, params=ROOT / 'config' / 'default.yaml', *extra):
    """Run bringup; return the process and its run folder (OUT/run, OUT/latest -> it)."""
    out = tmp_path / mode
    cmd = [sys.executable, '-m', 'dualstage_bringup.bringup_cli', '--params',
           str(params), '--pattern', str(pattern), '--out', str(out),
           '--name', 'run', '--mode', mode, '--timeout', '300', *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert (out / 'latest').resolve() == (out / 'run').resolve()
    return proc, out / 'run'


def test_lockstep_bringup_completes_within_every_limit_and_records_everything(tmp_path):
    from rosbags.highlevel import AnyReader
    from dualstage_sim.metrics import RATIO_KEYS
    proc, out = bringup(tmp_path, 'lockstep', ROOT / 'config' / 'patterns' / 'irregular.csv')
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert 'bringup: OK: the run finished; every limit met, every target reached' in proc.stdout
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['points_reached'] == metrics['points_total']
    for key in RATIO_KEYS:
        assert metrics[key] <= 1.0, key
    assert metrics['mpc_infeasible_steps'] == 0
    counts = json.loads((out / 'bag.counts.json').read_text())
    per_topic = counts['topics'] if 'topics' in counts else counts
    # an independent reader of the bag sees what the recorder received, per topic
    with AnyReader([out / 'bag']) as reader:
        seen = {}
        for conn, _, _ in reader.messages():
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
    for topic, c in per_topic.items():
        received = c['received'] if isinstance(c, dict) else c
        written = c['written'] if isinstance(c, dict) else c
        assert received == written == seen.get(topic, 0), topic
    # one arrival per target across processes, target 0's (tick 0) included (the topic is
    # volatile: the sim's start gate waited for the recorder on it), each the offline one
    assert seen['/dualstage/arrivals'] == metrics['points_total']
    import numpy as np

    from dualstage_bag import bag_reader
    from dualstage_sim.arrivals import arrivals_of_trajectory
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / 'irregular.csv')
    expected = arrivals_of_trajectory(run(scenario, pattern, progress=False).trajectory)
    recorded = [m.message for m in bag_reader.decode(out / 'bag', ['/dualstage/arrivals'])]
    assert [(a.target_index, a.visit_index, a.tick, a.reached) for a in recorded] == [
        (e.index, e.visit, e.tick, e.reached) for e in expected]
    np.testing.assert_allclose([(a.beam_error_x_m, a.beam_error_y_m) for a in recorded],
                               [e.beam_error_m for e in expected], rtol=0, atol=1e-9)
    assert 'recorded arrivals differ' not in proc.stderr
    assert sorted(out.glob('*.png'))
    # progress lines while it ran; a clean shutdown: no FATAL callback on a dead context
    assert 'bringup: run: sim time' in proc.stdout
    for log in (out / 'logs').glob('*.log'):
        assert 'context is invalid' not in log.read_text(), log
    run = json.loads((out / 'run.json').read_text())
    assert run['exit_status'] == 0 and run['end_event']['kind'] == 'FINISHED'
    assert counts['run_id'] == run['run_id'] and run['run_id'].startswith('run-')


@pytest.fixture(scope='module')
def realtime_run(tmp_path_factory):
    """
    One realtime bringup of the irregular pattern (processes, report), read by two tests.

    Misses are counted, not bounded (they measure the machine); the watchdogs are set so that
    a loaded machine cannot end the run in a safe stop (graph_harness). The same run serves
    the verdict test and the tick and CPU reports' test (test_realtime_timing checks those of
    the split composition): a realtime run of five processes costs ~30 s of CPU under load.
    The report without its plots (the verdict reads metrics.json; the lockstep test above
    checks a bringup's plots).
    """
    from graph_harness import LOADED_MACHINE_WATCHDOGS, params_file
    tmp_path = tmp_path_factory.mktemp('realtime')
    params = params_file(tmp_path / 'params.yaml', **LOADED_MACHINE_WATCHDOGS)
    return bringup(tmp_path, 'realtime', ROOT / 'config' / 'patterns' / 'irregular.csv',
                   params, '--no-plots')


def test_realtime_bringup_completes_and_reports_deadline_misses(realtime_run):
    """Realtime on a busy machine may miss deadlines and break limits: the exit says which."""
    from dualstage_sim.verdict import run_problems, verdict_line
    proc, out = realtime_run
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    metrics = json.loads((out / 'metrics.json').read_text())
    assert isinstance(metrics['deadline_misses'], int) and metrics['deadline_misses'] >= 0
    problems = run_problems(metrics)
    if proc.returncode == 0:
        assert not problems
    else:   # the exit status tells the truth, with the reason on one line
        assert f'bringup: FAILED: {verdict_line(problems)}' in proc.stderr, proc.stderr[-2000:]
    sim_log = (out / 'logs' / 'sim.log').read_text()
    assert 'deadline misses fine' in sim_log
    # the arrivals come from the ref and the plants alone: one per target in realtime too,
    # and report counts the reached ones (a late command shows as reached False)
    from dualstage_bag import bag_reader
    arrivals = [m.message for m in bag_reader.decode(out / 'bag', ['/dualstage/arrivals'])]
    assert [(a.target_index, a.visit_index) for a in arrivals] == [
        (j, j) for j in range(metrics['points_total'])]
    assert metrics['points_reached'] == sum(a.reached for a in arrivals)


def test_realtime_bringup_writes_sane_tick_and_cpu_reports(realtime_run):
    """A process per node (composed none): the structure of the reports, not the speed."""
    from test_realtime_timing import assert_sane_tick_and_cpu_reports
    proc, out = realtime_run
    assert_sane_tick_and_cpu_reports(proc, out, 'none')
