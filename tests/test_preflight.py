"""The run predicted at load (dualstage_sim.preflight): accepted patterns, refusals, bringup."""

from pathlib import Path

import pytest

from graph_harness import DEFAULT_PARAMS, IRREGULAR, params_file

SHORT = 'x,y,dwell_s\n0.0,0.0,0.0\n\n0.012,0.004,0.02\n0.047,-0.013,0.0\n0.048,-0.012,0.05\n'


def scenario_of(tmp_path: Path, **dotted):
    from dualstage_sim.scenario import Scenario
    return Scenario.from_yaml(params_file(tmp_path / 'p.yaml', **dotted))


def short_pattern(tmp_path: Path) -> Path:
    path = tmp_path / 'short.csv'
    path.write_text(SHORT)
    return path


def test_an_accepted_prediction_is_the_offline_run_and_lands_every_arrival(tmp_path):
    from dualstage_sim.arrivals import arrivals_of_trajectory
    from dualstage_sim.closed_loop import run
    from dualstage_sim.preflight import predict
    scenario = scenario_of(tmp_path)
    pattern = scenario.load_pattern(IRREGULAR)
    pre = predict(scenario, pattern, progress=False)
    assert pre.accepted and pre.problems == () and pre.missed == ()
    assert len(pre.arrivals) == len(pattern) and all(a.reached for a in pre.arrivals)
    offline = run(scenario, pattern, progress=False)
    assert list(pre.arrivals) == arrivals_of_trajectory(offline.trajectory)
    assert pre.inspection_time_s == offline.metrics['inspection_time_s']
    assert 'passes' in pre.summary() and f'{pre.inspection_time_s:.3f} s' in pre.summary()


def test_a_predicted_miss_is_refused_naming_each_target_its_row_error_and_tick(tmp_path):
    """
    A tolerance below the arrivals' rounding-level errors (1e-17 m): the targets whose beam
    error is not exactly 0 are predicted misses, each named with its row, error and tick.
    """
    from dualstage_sim.preflight import predict
    scenario = scenario_of(tmp_path, **{'sim.target_tol_m': 1e-20})
    path = short_pattern(tmp_path)
    pre = predict(scenario, scenario.load_pattern(path), progress=False)
    missed = [a for a in pre.arrivals if not a.reached]
    assert missed and not pre.accepted
    assert pre.problems == (f'targets reached {4 - len(missed)} of 4',)
    rows = {0: 2, 1: 4, 2: 5, 3: 6}           # the blank line moves the rows
    assert len(pre.missed) == len(missed)
    for line, a in zip(pre.missed, missed):
        assert line.startswith(f'target {a.index} (row {rows[a.index]}): beam error ')
        assert f'> sim.target_tol_m 1e-20 m at its arrival tick {a.tick} ' in line
    text = pre.refusal(str(path))
    assert text.startswith(f'{path}: refused at load: its predicted run fails (targets '
                           f'reached {4 - len(missed)} of 4)')
    assert f'{path}: {pre.missed[-1]}' in text


def test_an_unfinished_prediction_is_refused(tmp_path):
    from dualstage_sim.preflight import predict
    scenario = scenario_of(tmp_path, **{'sim.max_run_time_s': 0.2})
    pre = predict(scenario, scenario.load_pattern(short_pattern(tmp_path)), progress=False)
    assert not pre.accepted
    assert 'the run did not finish (sim.max_run_time_s)' in pre.problems
    assert pre.summary().startswith('preflight: the predicted run fails (')
    # target 1 arrives at tick 152 (0.152 s), targets 2 and 3 after the 0.2 s
    assert pre.missed == ('target 2 (row 5): never arrived (the run ended first)',
                          'target 3 (row 6): never arrived (the run ended first)')


def test_progress_lines_reach_a_callable_without_the_simulate_prefix(tmp_path):
    from dualstage_sim.preflight import predict
    scenario = scenario_of(tmp_path)
    lines = []
    predict(scenario, scenario.load_pattern(short_pattern(tmp_path)), progress=lines.append)
    assert lines and not any(line.startswith('simulate:') for line in lines)
    assert lines[-1].startswith('done at t =')


@pytest.mark.ros
def test_bringup_refuses_a_predicted_miss_before_any_process_or_folder(tmp_path, capsys):
    from dualstage_bringup import bringup_cli
    params = params_file(tmp_path / 'short.yaml', **{'sim.max_run_time_s': 0.2})
    path = short_pattern(tmp_path)
    out = tmp_path / 'out'
    code = bringup_cli.main(['--params', str(params), '--pattern', str(path),
                             '--out', str(out), '--domain-id', 'auto'])
    assert code == bringup_cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f'bringup: error: {path}: refused at load' in err
    assert f'{path}: target 3 (row 6): never arrived' in err
    assert not out.exists()       # nothing half-run: no run folder, no bag


def test_bringup_tells_the_sim_not_to_predict_again(tmp_path):
    from dualstage_bringup import bringup_cli
    find = lambda pkg, exe: Path('/bin') / exe   # noqa: E731
    for done in (True, False):
        plan = bringup_cli.graph_plan(DEFAULT_PARAMS, Path('/g.csv'), tmp_path / 'b',
                                      'lockstep', find=find, preflight_done=done)
        sim = next(c.argv for c in plan.nodes + [plan.last] if c.name == 'sim')
        assert ('sim.preflight:=false' in sim) == done
        assert all('sim.preflight:=false' not in c.argv
                   for c in plan.nodes if c.name != 'sim')


@pytest.mark.ros
@pytest.mark.process
def test_the_sim_node_refuses_a_predicted_miss_with_exit_2_before_tick_0(tmp_path):
    import subprocess
    from ament_index_python.packages import get_package_prefix
    exe = Path(get_package_prefix('dualstage_sim')) / 'lib' / 'dualstage_sim' / 'sim'
    params = params_file(tmp_path / 'short.yaml', **{'sim.max_run_time_s': 0.2})
    path = short_pattern(tmp_path)
    proc = subprocess.run([str(exe), '--ros-args', '--params-file', str(params), '-p',
                           f'pattern_file:={path}'], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert f'error: {path}: refused at load: its predicted run fails' in proc.stderr
    assert f'{path}: target 2 (row 5): never arrived' in proc.stderr
    assert 'tick 0' not in proc.stderr and 'started' not in proc.stderr


@pytest.mark.ros
def test_bringup_passes_the_governors_own_refusal_on_before_any_folder(tmp_path, capsys):
    """A coupled check of the governor (Prop. 1 at rest) fails inside the prediction."""
    from dualstage_bringup import bringup_cli
    params = params_file(tmp_path / 'dv.yaml', **{'governor.delta_vel_mps': 0.9})
    out = tmp_path / 'out'
    code = bringup_cli.main(['--params', str(params), '--pattern',
                             str(short_pattern(tmp_path)), '--out', str(out)])
    assert code == bringup_cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert 'bringup: error: governor.delta_vel_mps (0.9) is too large' in err
    assert 'Traceback' not in err and not out.exists()


def test_simulate_names_the_missed_targets_by_row_and_saves_the_run(tmp_path, capsys):
    """simulate is the run itself: a miss is exit 1, named as the preflight names it."""
    from dualstage_sim.simulate_cli import simulate_main
    params = params_file(tmp_path / 'short.yaml', **{'sim.max_run_time_s': 0.2})
    path = short_pattern(tmp_path)
    out = tmp_path / 'sim'
    code = simulate_main(['--params', str(params), '--pattern', str(path), '--out', str(out),
                          '--no-progress'])
    assert code == 1
    err = capsys.readouterr().err
    assert 'simulate: the run did not finish (sim.max_run_time_s)' in err
    assert f'simulate: {path}: target 2 (row 5): never arrived (the run ended first)' in err
    assert (out / 'metrics.json').is_file()
