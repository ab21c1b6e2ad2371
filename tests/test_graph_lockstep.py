"""The node graph in one executor, lockstep, against the offline closed loop (simulate)."""

import numpy as np
import pytest

from graph_harness import DEFAULT_PARAMS, GRID, IRREGULAR, params_file, run_graph_in_process

pytestmark = pytest.mark.ros

# Metrics that measure the computer (wall-clock solve times), not the run.
TIMING_METRICS = ('mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses')


@pytest.fixture
def rclpy_context():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


def offline_and_graph(pattern_path, rclpy_context, executor_kind='events',
                      params=DEFAULT_PARAMS, **graph_kwargs):
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(params)
    pattern = scenario.load_pattern(pattern_path)
    offline = run(scenario, pattern, progress=False)
    sim, received, wall = run_graph_in_process(params, pattern_path,
                                               executor_kind=executor_kind, **graph_kwargs)
    return scenario, pattern, offline, sim, received, wall


def assert_arrivals_as_offline(offline, received):
    """
    The published arrivals are those of the offline run's trajectory, one per target.

    Index (file row), visit, tick and reached exactly, beam error per axis to 1e-9 m, in
    visit order, each stamped with the sim time of its tick. Return them.
    """
    from dualstage_common import topics
    from dualstage_sim.arrivals import arrivals_of_trajectory
    expected = arrivals_of_trajectory(offline.trajectory)
    msgs = [m for t, m in received if t == topics.ARRIVALS]
    assert len(expected) == len(offline.trajectory.targets_m), 'offline run missed a target'
    got = [(m.target_index, m.visit_index, m.tick, m.reached) for m in msgs]
    assert got == [(a.index, a.visit, a.tick, a.reached) for a in expected]
    for m, a in zip(msgs, expected):
        np.testing.assert_allclose((m.beam_error_x_m, m.beam_error_y_m), a.beam_error_m,
                                   rtol=0, atol=1e-9)
        tf_ns = round(float(offline.trajectory.tf_s) * 1e9)
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == m.tick * tf_ns
    return msgs


def compare(scenario, pattern, offline, sim, received):
    from dualstage_sim.metrics import compute_metrics
    from dualstage_sim.recording import trajectory_from_messages
    assert sim.status == 'finished' and sim.exit_code == 0
    traj = trajectory_from_messages(scenario, pattern, received)
    n = offline.trajectory.ticks
    assert traj.ticks == n, 'graph and offline ran a different number of ticks'
    for channel in ('torque_nm', 'fine_cmd_m', 'coarse_pos_m', 'fine_pos_m', 'ref_pos_m'):
        np.testing.assert_allclose(getattr(traj, channel), getattr(offline.trajectory, channel),
                                   rtol=0, atol=1e-9, err_msg=channel)
    ours = compute_metrics(traj)
    theirs = compute_metrics(offline.trajectory.with_sampled_peaks())
    for key, value in theirs.items():
        if key in TIMING_METRICS:
            continue
        if isinstance(value, float):
            assert ours[key] == pytest.approx(value, rel=0, abs=1e-9), key
        else:
            assert ours[key] == value, key
    return ours


@pytest.mark.slow
def test_lockstep_graph_reproduces_simulate_on_default_scenario(rclpy_context):
    # The EventsExecutor runs the grid about 4x faster than the SingleThreadedExecutor (38 s
    # under load); both executors reproduce simulate on the irregular pattern below.
    scenario, pattern, offline, sim, received, wall = offline_and_graph(GRID, rclpy_context,
                                                                        'events')
    metrics = compare(scenario, pattern, offline, sim, received)
    assert metrics['points_reached'] == metrics['points_total']
    assert_arrivals_as_offline(offline, received)


@pytest.mark.parametrize('executor_kind', ['single', 'events'])
def test_lockstep_graph_reproduces_simulate_on_irregular_pattern(rclpy_context, executor_kind):
    scenario, pattern, offline, sim, received, wall = offline_and_graph(
        IRREGULAR, rclpy_context, executor_kind)
    compare(scenario, pattern, offline, sim, received)
    assert sim.misses_fine == 0 and sim.misses_coarse == 0
    msgs = assert_arrivals_as_offline(offline, received)
    assert [m.target_index for m in msgs] == list(range(len(pattern)))   # file order
    # the sim node's prediction at load (sim.preflight) is the run it then closed
    assert sim.preflight is not None and sim.preflight.accepted
    assert [(a.index, a.visit, a.tick, a.reached) for a in sim.preflight.arrivals] == \
        [(m.target_index, m.visit_index, m.tick, m.reached) for m in msgs]
    for a, m in zip(sim.preflight.arrivals, msgs):
        np.testing.assert_allclose(a.beam_error_m, (m.beam_error_x_m, m.beam_error_y_m),
                                   rtol=0, atol=1e-9)


def test_lockstep_arrivals_name_file_rows_in_optimized_order_and_report_counts_them(
        rclpy_context, tmp_path, capsys):
    # governor.visit_order optimized: the sim plans the arrivals in the governor's order and
    # names each target by its row in the file; the recording carries them and report
    # counts them, and an old recording without the topic still gives the same count.
    import json

    from dualstage_bag import bag_reader
    from dualstage_bag.bag_writer import BagWriter
    from dualstage_common import topics
    from dualstage_sim.report_cli import report_main
    params = params_file(tmp_path / 'optimized.yaml', **{'governor.visit_order': 'optimized'})
    bag = tmp_path / 'run'
    # capsys's sys.stderr has no file descriptor, which the EventsExecutor's faulthandler
    # needs: the graph runs outside it (the report's output below is what capsys is for)
    with capsys.disabled():
        scenario, pattern, offline, sim, received, wall = offline_and_graph(
            IRREGULAR, rclpy_context, params=params, recorder_out=bag)
    compare(scenario, pattern, offline, sim, received)
    msgs = assert_arrivals_as_offline(offline, received)
    order = [int(i) for i in pattern.file_index]
    assert order != sorted(order), 'the optimized order is the file order: nothing tested'
    assert [m.target_index for m in msgs] == order

    recorded = [m.message for m in bag_reader.decode(bag, [topics.ARRIVALS])]
    assert [(m.target_index, m.tick) for m in recorded] == \
        [(m.target_index, m.tick) for m in msgs]
    old = tmp_path / 'old'               # the same bag without the topic
    summary = bag_reader.bag_summary(bag)
    kept = [t for t in summary.topics if t != topics.ARRIVALS]
    with BagWriter(old) as writer:
        for topic in kept:
            info = summary.topics[topic]
            writer.add_topic(topic, info.msgtype, qos=info.offered_qos_profiles)
        for m in bag_reader.read_messages(bag, kept):
            writer.write(m.topic, m.data, m.log_time_ns)
    reports = []
    for path in (bag, old):
        assert report_main([str(path), '--params', str(params), '--pattern', str(IRREGULAR),
                            '--out', str(tmp_path / f'report_{path.name}'),
                            '--no-plots']) == 0   # the counts are compared
        captured = capsys.readouterr()
        assert 'warning' not in captured.err and 'target missed' not in captured.err
        reports.append(json.loads(captured.out))
    assert reports[0]['points_reached'] == reports[1]['points_reached'] == len(pattern)


def test_lockstep_sim_stops_safely_when_a_command_never_comes(rclpy_context):
    # No fine node: the sim waits for fine_cmd 0, then stops safely naming it, exit code 1.
    # The sim's timeout (3 s wall) leaves the live mpc time to answer state 0 even on a
    # loaded machine (else the sim would name the coarse_cmd first); 120 s only guards
    # against a hang.
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from dualstage_governor.governor_node import GovernorNode
    from dualstage_mpc.mpc_node import MpcNode
    from dualstage_sim.sim_node import SimNode
    from graph_harness import overrides
    ov = overrides(DEFAULT_PARAMS, IRREGULAR)
    nodes = [GovernorNode(parameter_overrides=ov), MpcNode(parameter_overrides=ov)]
    sim = SimNode(parameter_overrides=ov + [Parameter('sim.start_subscribers', value=2),
                                            Parameter('sim.lockstep_timeout_s', value=3.0)])
    executor = SingleThreadedExecutor()
    for n in nodes + [sim]:
        executor.add_node(n)
    t0 = time.perf_counter()
    sim.spin(executor, lambda: time.perf_counter() - t0 > 120)
    from dualstage_sim.safe_stop import Fault
    # at rest from the start: one safe-stop tick finds both stages resting
    assert sim.done and sim.fault == Fault.FINE_CMD and sim.fault_tick == 0
    assert sim.plants.tick == 1
    assert 'fine_cmd for tick 0' in sim.status and 'coarse_cmd' not in sim.status
    assert sim.status.startswith('safe stop') and sim.resent >= 1
    from dualstage_common.run_outcome import RunEnd
    assert sim.exit_code == RunEnd.SAFE_STOP
    executor.shutdown()
    for n in nodes + [sim]:
        n.destroy_node()
