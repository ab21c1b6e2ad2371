"""Tests for dualstage_fine.arrival_plan: arrivals exact, every planned tick within a_max,f."""

from pathlib import Path

from budget import examples
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import FineAxisConfig
from dualstage_fine.arrival_plan import ArrivalPlanner
from dualstage_fine.zoh_inverse import ZohInverse
from dualstage_sim.plants import FinePlant

ROOT = Path(__file__).resolve().parent.parent
TF_S = 1e-3
BOUND_M = 0.01 * (1.0 - 1e-12)
SUBSTEPS = 2000            # a dense look inside each tick (the plant's own integration)
# the plant (FinePlant, substeps) and the model (exact ZOH) agree to about 1e-11 m over a
# few ticks at these speeds: a planned arrival must land within 1 nm, where the clip it
# replaces left 1.6-3.3 um on the default grid
LANDING_TOL_M = 1e-9


def drawn_axis(scale_w: float, zeta: float, scale_a: float) -> FineAxisConfig:
    return FineAxisConfig(omega_radps=2 * np.pi * 100.0 * scale_w, zeta=zeta,
                          a_max_mps2=100.0 * scale_a)


def run_plan(axis, pos, vel, commands):
    """Return (positions after each tick, the largest |y''| of each tick) on the plant."""
    plant = FinePlant(axis, TF_S, substeps=SUBSTEPS)
    plant.reset(pos, vel)
    out, peaks = [], []
    for u in commands:
        plant.peak_abs_acc_mps2 = 0.0
        plant.advance(u)
        out.append(plant.pos_m)
        peaks.append(plant.peak_abs_acc_mps2)
    return out, peaks


def arrival_case(axis, rng, ticks=(2, 3), change_mps2=30.0):
    """A fine state and targets up to an arrival like the grid's: coarse moving, torque step."""
    speed = rng.uniform(-0.5, 0.5)                  # [m/s] -y_s' through the arrival
    n = int(rng.integers(ticks[0], ticks[1] + 1))
    change = rng.uniform(-change_mps2, change_mps2)  # [m/s^2] y_s'' step before the arrival
    s = speed + change * TF_S * np.arange(n)        # the targets' speed per tick
    targets = list(np.cumsum(s * TF_S) + rng.uniform(-1e-3, 1e-3))
    pos = targets[0] - s[0] * TF_S + rng.normal(0.0, 2e-7)
    vel = s[0] * rng.uniform(0.9, 1.1) + rng.normal(0.0, 0.02)
    return pos, vel, targets


def check_plan(axis, planner, pos, vel, targets, plan):
    """The plan lands on the last target, holds a_max,f in every tick, stays in the stroke."""
    assert len(plan.commands_m) == len(targets)
    positions, peaks = run_plan(axis, pos, vel, plan.commands_m)
    assert positions[-1] == pytest.approx(targets[-1], abs=LANDING_TOL_M)
    assert max(peaks) <= axis.a_max_mps2 * (1.0 + 1e-9), peaks
    assert all(abs(p) <= BOUND_M for p in positions[:-1])


@settings(derandomize=True, max_examples=examples(60, 15), deadline=None)
@given(scale_w=st.floats(0.3, 3.0), zeta=st.floats(0.3, 1.5), scale_a=st.floats(0.3, 3.0),
       seed=st.integers(0, 2 ** 31))
def test_every_plan_lands_on_the_arrival_within_the_acceleration_limit(scale_w, zeta,
                                                                       scale_a, seed):
    axis = drawn_axis(scale_w, zeta, scale_a)
    planner = ArrivalPlanner(ZohInverse(axis, TF_S), axis.a_max_mps2, BOUND_M)
    pos, vel, targets = arrival_case(axis, np.random.default_rng(seed))
    plan = planner.plan(pos, vel, targets)
    tracking = planner.tracking(pos, vel, targets)
    if tracking is not None:
        assert plan == tracking          # nothing to plan: the one-step inverses unchanged
        inv = planner.inverse
        assert plan.commands_m[0] == inv.command_to(targets[0], pos, vel)
    if plan is not None:
        check_plan(axis, planner, pos, vel, targets, plan)


def test_arrivals_whose_tracking_clips_are_planned_and_land():
    """On the default fine stage, most cases whose last tick clips get a plan that lands."""
    axis = FineAxisConfig()
    planner = ArrivalPlanner(ZohInverse(axis, TF_S), axis.a_max_mps2, BOUND_M)
    rng = np.random.default_rng(7)
    clipping = planned = 0
    for _ in range(600):
        pos, vel, targets = arrival_case(axis, rng)
        if planner.tracking(pos, vel, targets) is not None:
            continue
        clipping += 1
        plan = planner.plan(pos, vel, targets)
        if plan is not None:
            planned += 1
            check_plan(axis, planner, pos, vel, targets, plan)
            # the tracking of the last tick clips; the plan's does not
            inv = planner.inverse
            last_state = plan.states[-1]
            assert plan.commands_m[-1] == inv.command_to(targets[-1], *last_state)
    assert clipping >= 50                   # the drawn cases do reach the clip
    assert planned >= 0.5 * clipping        # and the plan turns most of them into landings
    assert planner.planned == planned and planner.unplannable == clipping - planned


def test_the_linear_program_plans_what_the_short_plans_cannot():
    """Up to 8 ticks ahead and harder targets: the LP lands where depths 1-2 find nothing."""
    axis = FineAxisConfig()
    planner = ArrivalPlanner(ZohInverse(axis, TF_S), axis.a_max_mps2, BOUND_M)
    rng = np.random.default_rng(11)
    for _ in range(100):
        pos, vel, targets = arrival_case(axis, rng, ticks=(5, 8), change_mps2=80.0)
        plan = planner.plan(pos, vel, targets)
        if plan is not None:
            check_plan(axis, planner, pos, vel, targets, plan)
    assert planner.lp_solved >= 5


def test_a_single_tick_is_never_planned_and_bad_limits_are_refused():
    axis = FineAxisConfig()
    planner = ArrivalPlanner(ZohInverse(axis, TF_S), axis.a_max_mps2, BOUND_M)
    assert planner.plan(0.0, 0.0, [5e-3]) is None     # the clip of a 5 mm jump stays a clip
    with pytest.raises(ValueError, match='depth'):
        ArrivalPlanner(ZohInverse(axis, TF_S), 100.0, BOUND_M, depth=3)
    with pytest.raises(ValueError, match='> 0'):
        ArrivalPlanner(ZohInverse(axis, TF_S), 0.0, BOUND_M)


def grid_run(**governor):
    """Return (beam errors at the 80 arrivals [m], metrics, arrival plan counts) of grid."""
    import dataclasses
    from dualstage_sim.arrivals import arrivals_of_trajectory
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    scenario = dataclasses.replace(scenario, governor=dataclasses.replace(
        scenario.governor, **governor))
    pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / 'grid.csv')
    result = run(scenario, pattern, progress=False)
    errors = [float(np.hypot(*a.beam_error_m))
              for a in arrivals_of_trajectory(result.trajectory)]
    return errors, result.metrics, result.arrival_plans


@pytest.mark.slow
def test_every_arrival_of_the_default_grid_is_exact():
    """The default grid: the clip left 1.6-3.3 um at 60 arrivals; planned, every one lands."""
    errors, metrics, plans = grid_run()
    assert metrics['points_reached'] == metrics['points_total'] == 80
    assert plans['planned'] > 0 and plans['unplannable'] == 0    # RunResult.arrival_plans
    assert len(errors) == 80 and max(errors) <= LANDING_TOL_M
    assert metrics['max_fine_accel_ratio'] <= 1.0


@pytest.mark.slow
def test_every_arrival_of_the_grid_is_exact_with_bisect_and_no_cruise_cap():
    """bisect without the cruise cap: 77/80 before the LP plans (up to 19 um), now 80 exact."""
    errors, metrics, plans = grid_run(speed_search='bisect', cruise_cap_factor=0.0)
    assert len(errors) == 80 and max(errors) <= LANDING_TOL_M
    assert plans['lp_solved'] > 0 and plans['unplannable'] == 0
    assert metrics['max_fine_accel_ratio'] <= 1.0
