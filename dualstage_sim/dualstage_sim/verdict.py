"""The judgement of a run's metrics, shared by `simulate` and `bringup` (ROS-free)."""

from __future__ import annotations

from typing import List, Mapping

from dualstage_sim.metrics import RATIO_KEYS


def run_problems(metrics: Mapping[str, object]) -> List[str]:
    """
    Return what makes a run a failure, one short phrase each (empty: the run passed).

    A failure: a limit ratio above 1 (or not measured), a target not reached, no inspection
    time (the run did not end on its last target), an MPC step without a solved QP.
    """
    problems = []
    broken = []
    for key in RATIO_KEYS:
        value = metrics.get(key)
        if value is None:
            broken.append(f'{key} not measured')
        elif value > 1.0:
            broken.append(f'{key} {value:.3g} > 1')
    if broken:
        problems.append('limit broken: ' + ', '.join(broken))
    reached, total = metrics.get('points_reached'), metrics.get('points_total')
    if reached is None or total is None or reached < total:
        problems.append(f'targets reached {reached} of {total}')
    if metrics.get('inspection_time_s') is None:
        problems.append('no inspection time (the run did not end on its last target)')
    infeasible = metrics.get('mpc_infeasible_steps')
    if infeasible is None or infeasible > 0:
        problems.append(f'{infeasible} MPC steps not solved (infeasible or failed)')
    return problems


def verdict_line(problems: List[str]) -> str:
    """Return the one-line reason of a failed run ('' when there is none)."""
    return '; '.join(problems)
