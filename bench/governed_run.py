"""
One governed closed-loop run for the bench scripts (throughput, speed_search): shared helper.

A run is config/default.yaml (or another params YAML) with governor overrides, on a pattern
CSV, through dualstage_sim.closed_loop.run (what `simulate` runs). It is judged as everywhere
else in the project: dualstage_sim.verdict.run_problems on the run's metrics, whose limit
ratios are measured on the plants' own trajectories (every ratio <= 1, every target reached,
an inspection time, no MPC step unsolved), and the run must have finished.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
import sys
import time
from typing import Any, Mapping

import bench_paths  # noqa: F401 - puts the sources on sys.path

from dualstage_sim.closed_loop import run  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402
from dualstage_sim.verdict import run_problems  # noqa: E402


def run_governed(params: str | Path, pattern_path: str | Path, overrides: Mapping[str, Any],
                 pattern_name: str, machine: str, tag: str) -> dict:
    """
    Run the closed loop with the governor overrides; return what the bench tables need.

    Returns {'pattern', 'machine', 'metrics', 'end' (finished, STALLED or time cap), 'ok'
    (finished and no verdict problem), 'problems' (verdict phrases), 'wall_s'}; prints one
    progress line to stderr prefixed with tag.
    """
    base = Scenario.from_yaml(params)
    scenario = dataclasses.replace(base, governor=dataclasses.replace(base.governor,
                                                                      **overrides))
    pattern = scenario.load_pattern(pattern_path)
    t0 = time.perf_counter()
    result = run(scenario, pattern, progress=False)
    wall = time.perf_counter() - t0
    m = result.metrics
    end = 'finished' if result.finished else ('STALLED' if result.stalled else 'time cap')
    problems = run_problems(m)
    print(f'{tag}: {pattern_name} / {machine}: {m["inspection_time_s"]} s, '
          f'{m["points_reached"]}/{m["points_total"]} targets, {end}, {wall:.1f} s wall',
          file=sys.stderr, flush=True)
    return {'pattern': pattern_name, 'machine': machine, 'metrics': m, 'end': end,
            'ok': result.finished and not problems, 'problems': problems, 'wall_s': wall}
