"""The node graph in one executor, lockstep, against the offline closed loop (simulate)."""

import numpy as np
import pytest

from graph_harness import DEFAULT_PARAMS, GRID, IRREGULAR, run_graph_in_process

pytestmark = pytest.mark.ros

# Metrics that measure the computer (wall-clock solve times), not the run.
TIMING_METRICS = ('mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses')


@pytest.fixture
def rclpy_context():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


def offline_and_graph(pattern_path, rclpy_context, executor_kind='single'):
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(pattern_path)
    offline = run(scenario, pattern, progress=False)
    sim, received, wall = run_graph_in_process(DEFAULT_PARAMS, pattern_path,
                                               executor_kind=executor_kind)
    return scenario, pattern, offline, sim, received, wall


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


@pytest.mark.parametrize('executor_kind', ['single', 'events'])
def test_lockstep_graph_reproduces_simulate_on_irregular_pattern(rclpy_context, executor_kind):
    scenario, pattern, offline, sim, received, wall = offline_and_graph(
        IRREGULAR, rclpy_context, executor_kind)
    compare(scenario, pattern, offline, sim, received)
    assert sim.misses_fine == 0 and sim.misses_coarse == 0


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
