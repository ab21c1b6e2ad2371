"""
Per-step compute times of the governor and the MPC, for bench/throughput.py's goals.

Both run alone (no worker pool beside them), one after the other, on one pattern and the
params YAML of the closed-loop runs:
- the governor: Governor.step() until FINISHED (bench/governor.py's run), time per step;
- the MPC: DualAxisMpc.solve with OSQP at horizon_n (the paper's N = 40) for both axes on
  the governor's horizons of that pattern, the exact coarse plant following the torques
  (bench/mpc.py's paired loop, OSQP only), time per step of both axes together.
Each is repeated REPEATS times and the repeat with the lowest statistic the goal reads is kept
(the governor's p99, the MPC's mean): on a shared machine the other processes only add time
(timeit's rule), and every repeat computes the same steps (the same decisions: the stored
trajectories of tests/data). The load average goes with the numbers.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import bench_paths  # noqa: F401 - puts the sources on sys.path

import numpy as np  # noqa: E402

from dualstage_common.params import load_params_yaml  # noqa: E402
from dualstage_common.pattern import load_pattern_csv  # noqa: E402
from dualstage_common.plant_config import PlantConfig  # noqa: E402
from dualstage_governor.config import GovernorConfig  # noqa: E402
from dualstage_governor.governor import pattern_reach_m  # noqa: E402
from dualstage_mpc.config import MpcConfig  # noqa: E402
import governor as governor_bench  # noqa: E402 - bench/governor.py
import mpc as mpc_bench  # noqa: E402 - bench/mpc.py

MAX_STEPS = 100000
REPEATS = 10


def governor_step_times_s(params: str | Path, pattern_path: str | Path,
                          repeats: int = REPEATS) -> np.ndarray:
    """Return the time of every Governor.step() [s] to FINISHED, of the best-p99 repeat."""
    flat = load_params_yaml(params)
    plant, cfg = PlantConfig.from_params(flat), GovernorConfig.from_params(flat)
    pattern = load_pattern_csv(pattern_path, pattern_reach_m(plant, cfg))
    best = None
    for _ in range(repeats):
        r = governor_bench.run(plant, cfg, pattern, MAX_STEPS)
        if not r['finished']:
            raise RuntimeError(f'the governor did not finish {pattern_path}')
        t = r['times_s']
        if best is None or np.percentile(t, 99) < np.percentile(best, 99):
            best = t
    return best


def mpc_solve_times_s(params: str | Path, pattern_path: str | Path, horizon_n: int,
                      repeats: int = REPEATS) -> tuple[np.ndarray, np.ndarray, float]:
    """
    Return the best-mean repeat's times of each DualAxisMpc.solve with OSQP, both axes.

    (wall [s], CPU of the thread [s], ADMM iterations per axis and step); CPU time leaves out
    the time the thread waited for a core (another process on the shared machine).
    """
    flat = load_params_yaml(params)
    base = PlantConfig.from_params(flat)
    plant = dataclasses.replace(base, timing=dataclasses.replace(base.timing,
                                                                 horizon_n=horizon_n))
    gcfg = GovernorConfig.from_params(flat)
    steps = list(mpc_bench.governor_steps(plant, gcfg, Path(pattern_path)))
    first = steps[0]
    x0 = np.array([[first.ref_pos_m[0, 0], 0.0], [first.ref_pos_m[0, 1], 0.0]])
    best, cpu, iterations = None, None, 0.0
    for _ in range(repeats):
        rec = mpc_bench.run_paired(plant, x0, (s.horizon for s in steps), ('osqp',),
                                   MpcConfig.from_params(flat))
        t = np.asarray(rec['osqp']['t'])
        if best is None or t.mean() < best.mean():
            best, cpu = t, np.asarray(rec['osqp']['cpu'])
            iterations = float(np.mean(rec['osqp']['it'])) / 2.0
    return best, cpu, iterations
