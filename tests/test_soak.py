"""
Soak (issue 7): back-to-back offline runs of the default scenario in one process.

Every run must give the same metrics and trajectory (wall-clock timings excluded), and the
resident memory after gc must not grow by more than 10 % from run 2 to run 10 (run 1 pays
for imports, solver setup and caches). glibc keeps freed blocks in its arenas: measured on
this machine, RSS went 70 -> 94 MB over 10 runs with a constant Python heap and object count
(tracemalloc flat at 1.9 MB, but 8x slower, so not used here); malloc_trim(0) after gc returns
that free memory (87 -> 92 MB, flat from run 6), so what remains is what the process holds.
"""

import ctypes
import ctypes.util
import gc
import os
from pathlib import Path

import numpy as np
import pytest

from dualstage_sim.closed_loop import run
from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
RUNS = 10
TIMING_KEYS = {'mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses'}
WALL_CLOCK_CHANNELS = {'mpc_solve_s', 'step_compute_s'}   # trajectory arrays of wall time


def current_rss_bytes() -> int:
    """Return the resident set size of this process now (Linux /proc)."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def release_free_memory() -> None:
    """Collect garbage and hand glibc's free arena memory back to the kernel (if glibc)."""
    gc.collect()
    name = ctypes.util.find_library('c')
    trim = getattr(ctypes.CDLL(name), 'malloc_trim', None) if name else None
    if trim is not None:
        trim(0)


@pytest.mark.slow
@pytest.mark.skipif(not Path('/proc/self/statm').exists(), reason='needs Linux /proc')
def test_back_to_back_offline_runs_are_identical_and_do_not_leak():
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / 'grid.csv')
    metrics, rss = [], []
    first_trajectory = None
    for _ in range(RUNS):
        result = run(scenario, pattern, progress=False)
        assert result.finished and not result.stalled
        metrics.append({k: v for k, v in result.metrics.items() if k not in TIMING_KEYS})
        if first_trajectory is None:
            first_trajectory = result.trajectory
        else:
            assert result.trajectory.keys() == first_trajectory.keys()
            for name, value in first_trajectory.items():
                if name in WALL_CLOCK_CHANNELS:
                    continue
                np.testing.assert_array_equal(result.trajectory[name], value, err_msg=name)
        del result
        release_free_memory()
        rss.append(current_rss_bytes())
    for i, m in enumerate(metrics[1:], start=2):
        assert m == metrics[0], f'run {i} differs from run 1'
    assert metrics[0]['points_reached'] == metrics[0]['points_total']
    growth = (rss[-1] - rss[1]) / rss[1]
    assert growth < 0.10, f'RSS after runs 1..{RUNS} [bytes]: {rss}'


GRAPH_RUNS = 3


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(not Path('/proc/self/statm').exists(), reason='needs Linux /proc')
def test_back_to_back_lockstep_graph_runs_are_identical_and_do_not_leak():
    """Run the four nodes in one executor GRAPH_RUNS times (irregular pattern, ~6 s each)."""
    import rclpy

    from graph_harness import DEFAULT_PARAMS, IRREGULAR, run_graph_in_process
    from dualstage_sim.metrics import compute_metrics
    from dualstage_sim.recording import trajectory_from_messages

    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(IRREGULAR)
    metrics, rss = [], []
    first = None
    for _ in range(GRAPH_RUNS):
        rclpy.init()
        try:
            sim, received, _ = run_graph_in_process(DEFAULT_PARAMS, IRREGULAR)
            assert sim.status == 'finished'
            traj = trajectory_from_messages(scenario, pattern, received)
        finally:
            rclpy.try_shutdown()
        metrics.append({k: v for k, v in compute_metrics(traj).items() if k not in TIMING_KEYS})
        if first is None:
            first = {k: traj[k] for k in ('torque_nm', 'fine_cmd_m', 'coarse_pos_m',
                                          'fine_pos_m', 'ref_pos_m')}
        else:
            for name, value in first.items():
                np.testing.assert_array_equal(traj[name], value, err_msg=name)
        del sim, received, traj
        release_free_memory()
        rss.append(current_rss_bytes())
    for i, m in enumerate(metrics[1:], start=2):
        assert m == metrics[0], f'graph run {i} differs from graph run 1'
    assert metrics[0]['points_reached'] == metrics[0]['points_total']
    growth = (rss[-1] - rss[1]) / rss[1]
    assert growth < 0.10, f'RSS after graph runs 1..{GRAPH_RUNS} [bytes]: {rss}'
