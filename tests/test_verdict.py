"""The run verdict shared by simulate and bringup (dualstage_sim.verdict)."""

from dualstage_sim.metrics import RATIO_KEYS
from dualstage_sim.verdict import run_problems, verdict_line


def good_metrics():
    metrics = {key: 0.5 for key in RATIO_KEYS}
    metrics.update(points_total=8, points_reached=8, inspection_time_s=3.2,
                   mpc_infeasible_steps=0)
    return metrics


def test_a_clean_run_has_no_problem():
    assert run_problems(good_metrics()) == [] and verdict_line([]) == ''


def test_each_failure_is_named_on_one_line():
    metrics = good_metrics()
    metrics.update(max_fine_stroke_ratio=7.47, points_reached=1, points_total=80,
                   mpc_infeasible_steps=392, inspection_time_s=None)
    metrics['max_coarse_speed_ratio'] = None
    line = verdict_line(run_problems(metrics))
    assert '\n' not in line
    for part in ('max_fine_stroke_ratio 7.47 > 1', 'max_coarse_speed_ratio not measured',
                 'targets reached 1 of 80', 'no inspection time', '392 MPC steps not solved'):
        assert part in line, line


def test_a_ratio_of_exactly_one_is_within_the_limit():
    metrics = good_metrics()
    metrics['max_coarse_torque_ratio'] = 1.0
    assert run_problems(metrics) == []
    metrics['max_coarse_torque_ratio'] = 1.0 + 1e-12
    assert run_problems(metrics) == [f'limit broken: max_coarse_torque_ratio {1.0:.3g} > 1']
