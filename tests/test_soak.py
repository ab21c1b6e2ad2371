"""
Soak (issue 7): back-to-back runs of the default scenario in one process.

Every run must give the same metrics and trajectory (wall-clock timings excluded), and memory
must grow less than 10 % from run 2 to run 10 (issue 7's criterion). Memory is the anonymous
resident memory (RssAnon; file-backed code pages come and go with the machine's memory
pressure) after gc and malloc_trim(0), in a child process with Python's small-object allocator
off (PYTHONMALLOC=malloc) and glibc's mmap threshold fixed (MALLOC_MMAP_THRESHOLD_=128 KiB: a
dynamic threshold keeps freed large arrays resident).

Why PYTHONMALLOC=malloc (measured on the default scenario, grid.csv, probe outside this module,
13 processes, some run 2-4 at a time to load the 2 cores): with the default allocator
(pymalloc), RssAnon after run 2 ranged from 42.7 to 59.6 MB between processes and ended at
59.3-60.1 MB in every process, reached by run 7 at the latest (run 2 -> last: +40 %, +25 %, +11
%, +9 % in 4 processes, <= 1.7 % in the other 9), while the bytes in allocated Python blocks
stayed at 19.47-19.48 MB from run 2 on. All of the growth is pymalloc's 1 MiB arenas (smaps:
anonymous mappings outside [heap]; glibc's heap, the thread count (3: main + one OpenBLAS
worker each for numpy and scipy) and the gc.get_objects() counts by type stay the same): a
run's transient tick lists need 42 arenas (the arena high-water mark is 42 after run 1 and
stays 42 through run 10), and after the run pymalloc keeps every arena in which any block
survives (22-42 after run 1, depending on where long-lived objects landed); it returns an arena
only when all its pools are empty, never releases the free pools of a partly used arena, and
malloc_trim cannot reach them. Later runs refill the freed arenas to the same 42 and pin them,
so RssAnon climbs from a process-dependent level to pymalloc's per-run peak, ~42 MiB of arenas
for ~19.5 MB of live objects. That is retention bounded by one run's peak, not a leak.
tracemalloc (runs 2..7) finds ~8 KB of live Python memory added per run, in osqp's interface
(enum __members__ look-ups, importlib) and free-list churn, nothing of ours.

With PYTHONMALLOC=malloc every Python object is a glibc malloc chunk, and malloc_trim(0) gives
back the free pages anywhere in glibc's arenas (not only the top). RssAnon then counts the
pages holding live allocations of every kind (Python objects, numpy buffers, OSQP workspaces,
OpenBLAS buffers) plus page-granular fragmentation; what it leaves out is only memory an
allocator keeps free for reuse, so a leak still shows. Measured in this test's child (3
processes, 2 of them side by side): RssAnon +2.0 to +2.3 % from run 2 to run 10 (e.g. 49.65 ->
50.75 MB), +0.3 to +0.6 % over runs 6..10, the step shrinking run by run (glibc's heap
settling); over 30 runs flat at 50.85-50.95 MB from run 20 on (+-50 KB). glibc's bytes in use
(mallinfo2 uordblks + hblkhd) +0.10 to +0.11 % from run 2 to run 10, < 1 KB per run by run 20.
Keeping 1/20 of each run's trajectory alive (a deliberate leak, ~160 KB per run) gives +6.4 %
from run 2 to 10, +2.6 % over runs 6..10 and +3.0 % in use: the last two bounds fail on it.
(The loop used to keep every run's metrics dict; with that, RssAnon still crept ~35 KB per run
at runs 20..30; it now keeps run 1's results and only later mismatches.) The test asserts the
issue's criterion (RssAnon run 2 -> 10 < 10 %), that RssAnon grows < 2 % over the second half
(runs 6..10, where a per-run leak shows linearly) and that glibc's bytes in use grow < 1 % from
run 2 to run 10 (sys.getallocatedblocks() counts pymalloc blocks only; it must be 0 in the
child, which checks that the allocator setting took effect).
"""

import ctypes
import ctypes.util
import gc
import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from dualstage_sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent
RUNS = 10
TIMING_KEYS = {'mpc_solve_ms_mean', 'mpc_solve_ms_p99', 'deadline_misses'}
WALL_CLOCK_CHANNELS = {'mpc_solve_s', 'step_compute_s'}   # trajectory arrays of wall time
PACKAGES = ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
            'dualstage_sim', 'dualstage_bag', 'dualstage_bringup')


def current_rss_bytes() -> int:
    """
    Return the anonymous resident memory of this process now (Linux /proc, RssAnon).

    Anonymous only: file-backed pages (the code of numpy, scipy, OpenBLAS) are evicted and
    faulted in again as the machine's memory pressure changes, which is not a leak.
    """
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('RssAnon:'):
                return int(line.split()[1]) * 1024
    raise RuntimeError('no RssAnon in /proc/self/status')


def release_free_memory() -> None:
    """Collect garbage and hand glibc's free arena memory back to the kernel (if glibc)."""
    gc.collect()
    name = ctypes.util.find_library('c')
    trim = getattr(ctypes.CDLL(name), 'malloc_trim', None) if name else None
    if trim is not None:
        trim(0)


class _MallInfo2(ctypes.Structure):
    """glibc's struct mallinfo2 (glibc >= 2.33)."""

    _fields_ = [(name, ctypes.c_size_t) for name in (
        'arena', 'ordblks', 'smblks', 'hblks', 'hblkhd', 'usmblks', 'fsmblks', 'uordblks',
        'fordblks', 'keepcost')]


def malloc_in_use_bytes() -> int:
    """Return glibc's bytes in allocated chunks (mallinfo2: uordblks + mmapped hblkhd)."""
    lib = ctypes.CDLL(ctypes.util.find_library('c'))
    lib.mallinfo2.restype = _MallInfo2
    info = lib.mallinfo2()
    return info.uordblks + info.hblkhd


def _has_glibc_mallinfo2() -> bool:
    name = ctypes.util.find_library('c')
    return bool(name) and hasattr(ctypes.CDLL(name), 'mallinfo2')


def soak_offline(runs: int) -> dict:
    """Run the default scenario on grid.csv runs times; return metrics, RSS, heap use."""
    from dualstage_sim.closed_loop import run
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / 'grid.csv')
    # Only run 1's results are kept (later runs keep nothing but mismatches and the memory
    # numbers), so the soak loop itself adds no per-run objects worth measuring.
    rss, in_use, blocks = [], [], []
    first_metrics, first_traj = None, None
    metrics_differ, traj_differs = {}, []
    for i in range(1, runs + 1):
        result = run(scenario, pattern, progress=False)
        assert result.finished and not result.stalled
        metrics = {k: v for k, v in result.metrics.items() if k not in TIMING_KEYS}
        traj = {k: v for k, v in result.trajectory.arrays().items()
                if k not in WALL_CLOCK_CHANNELS}
        if first_metrics is None:
            first_metrics, first_traj = metrics, traj
        else:
            if metrics != first_metrics:
                metrics_differ[i] = {k: v for k, v in metrics.items()
                                     if first_metrics.get(k) != v}
            if traj.keys() != first_traj.keys() or any(
                    not np.array_equal(traj[k], first_traj[k]) for k in first_traj):
                traj_differs.append(i)
        del result, traj, metrics
        release_free_memory()
        rss.append(current_rss_bytes())
        in_use.append(malloc_in_use_bytes())
        blocks.append(sys.getallocatedblocks())
    return {'metrics': first_metrics, 'metrics_differ': metrics_differ,
            'trajectory_differs': traj_differs, 'rss': rss, 'in_use': in_use,
            'blocks': blocks}


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.skipif(not Path('/proc/self/status').exists(), reason='needs Linux /proc')
@pytest.mark.skipif(not _has_glibc_mallinfo2(), reason='needs glibc >= 2.33 (mallinfo2)')
def test_back_to_back_offline_runs_are_identical_and_do_not_leak():
    path = os.pathsep.join([str(ROOT / p) for p in PACKAGES] + [os.environ.get('PYTHONPATH', '')])
    env = dict(os.environ, PYTHONMALLOC='malloc', MALLOC_MMAP_THRESHOLD_=str(128 * 1024),
               PYTHONPATH=path)
    proc = subprocess.run([sys.executable, __file__, str(RUNS)], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    metrics, rss, in_use = out['metrics'], out['rss'], out['in_use']
    assert out['blocks'] == [0] * RUNS, 'pymalloc still on in the child (PYTHONMALLOC=malloc)'
    assert out['trajectory_differs'] == [], 'runs whose trajectory differs from run 1'
    assert out['metrics_differ'] == {}, \
        f"run: metrics that differ from run 1's: {out['metrics_differ']}"
    assert metrics['points_reached'] == metrics['points_total']
    print(f'RssAnon growth run 2 -> {RUNS}: {(rss[-1] - rss[1]) / rss[1]:.1%}; {rss}; '
          f'malloc in use: {(in_use[-1] - in_use[1]) / in_use[1]:.2%}; {in_use}')
    assert (rss[-1] - rss[1]) / rss[1] < 0.10, f'RssAnon after runs 1..{RUNS} [bytes]: {rss}'
    half = RUNS // 2
    assert (rss[-1] - rss[half]) / rss[half] < 0.02, \
        f'RssAnon after runs 1..{RUNS} [bytes]: {rss}'
    assert (in_use[-1] - in_use[1]) / in_use[1] < 0.01, \
        f'glibc bytes in use after runs 1..{RUNS}: {in_use}'


GRAPH_RUNS = 3


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(not Path('/proc/self/status').exists(), reason='needs Linux /proc')
def test_back_to_back_lockstep_graph_runs_are_identical_and_do_not_leak():
    """Run the four nodes in one executor GRAPH_RUNS times (irregular pattern, ~6 s each)."""
    import rclpy

    from graph_harness import DEFAULT_PARAMS, IRREGULAR, run_graph_in_process
    from dualstage_sim.metrics import compute_metrics
    from dualstage_sim.recording import trajectory_from_messages

    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(IRREGULAR)
    metrics, rss, blocks = [], [], []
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
            first = {k: getattr(traj, k) for k in ('torque_nm', 'fine_cmd_m', 'coarse_pos_m',
                                                   'fine_pos_m', 'ref_pos_m')}
        else:
            for name, value in first.items():
                np.testing.assert_array_equal(getattr(traj, name), value, err_msg=name)
        del sim, received, traj
        release_free_memory()
        rss.append(current_rss_bytes())
        blocks.append(sys.getallocatedblocks())
    for i, m in enumerate(metrics[1:], start=2):
        assert m == metrics[0], f'graph run {i} differs from graph run 1'
    assert metrics[0]['points_reached'] == metrics[0]['points_total']
    # In the pytest process (allocator policy not fixed): RSS is reported, the Python heap
    # is what is checked; the RSS bound of the offline soak is in a clean child process.
    assert (blocks[-1] - blocks[1]) / blocks[1] < 0.01, f'Python heap blocks: {blocks}; ' \
        f'RSS [bytes]: {rss}'


if __name__ == '__main__':
    print(json.dumps(soak_offline(int(sys.argv[1]))))
