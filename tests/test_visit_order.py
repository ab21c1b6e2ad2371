"""Tests of governor.visit_order: the move time model, the reordering and its bookkeeping."""

import dataclasses
from pathlib import Path

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.horizon import EventKind
from dualstage_common.params import ParamError
from dualstage_common.pattern import Pattern, PatternError
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.governor import Governor
from dualstage_governor.visit_order import apply_visit_order, bang_bang_time_s
from dualstage_governor.visit_order import MoveTimeModel, optimized_order, path_cost_s

PLANT = PlantConfig.from_params({})
OPTIMIZED = GovernorConfig(visit_order='optimized')
PATTERN_DIR = Path(__file__).resolve().parent.parent / 'config' / 'patterns'
# a model with the cruise cap (factor 1; the default is 0, off since issue 13)
MODEL = MoveTimeModel.from_plant(PLANT, OPTIMIZED.delta_pos_m, 1.0)


targets_strategy = st.integers(3, 30).flatmap(lambda n: st.lists(
    st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), min_size=n, max_size=n,
    unique_by=lambda p: (round(p[0], 4), round(p[1], 4))))


# ----------------------------------------------------------------------- move time model

def test_model_from_default_plant():
    d = PLANT.stroke_bound_m('x')
    w = d - OPTIMIZED.delta_pos_m
    assert MODEL.field_m == pytest.approx((w, w))
    assert MODEL.fine_v_mps[0] == pytest.approx(PLANT.ref_v_max_mps('x'))
    assert MODEL.fine_a_mps2[0] == pytest.approx(PLANT.ref_a_max_mps2('x'))
    # The coarse cruise is eq. 19's steady cruise (d - delta_pos) / Ts, below v_max,s.
    assert MODEL.coarse_v_mps[0] == pytest.approx(w / PLANT.timing.ts_s)
    assert MODEL.coarse_v_mps[0] < PLANT.coarse.x.v_max_mps
    c = PLANT.coarse.x
    assert MODEL.coarse_a_mps2[0] == pytest.approx(c.gain_n_per_nm * c.u_max_nm / c.inertia_kg)
    # Without the cruise cap the coarse stage cruises at its own limit.
    uncapped = MoveTimeModel.from_plant(PLANT, OPTIMIZED.delta_pos_m, 0.0)
    assert uncapped.coarse_v_mps[0] == PLANT.coarse.x.v_max_mps


def test_bang_bang_time_matches_eq_8():
    v, a = 2.0, 80.0
    # Triangle: 2 sqrt(D / a); trapezoid: D / v + v / a; both agree at D = v^2 / a.
    assert bang_bang_time_s(0.01, v, a) == pytest.approx(2 * np.sqrt(0.01 / a))
    assert bang_bang_time_s(0.2, v, a) == pytest.approx(0.2 / v + v / a)
    knee = v * v / a
    assert bang_bang_time_s(knee, v, a) == pytest.approx(knee / v + v / a)
    assert bang_bang_time_s(0.0, v, a) == 0.0


def test_a_move_within_the_fine_field_costs_its_fine_stage_time():
    w = MODEL.field_m[0]
    for dist in (0.001, 0.5 * w, w):
        t = float(MODEL.move_time_s(np.array([dist, 0.0])))
        assert t == pytest.approx(float(bang_bang_time_s(dist, MODEL.fine_v_mps[0],
                                                         MODEL.fine_a_mps2[0])))


def test_a_longer_move_is_coarse_limited():
    w = MODEL.field_m[0]
    dist = 0.1
    t = float(MODEL.move_time_s(np.array([dist, 0.0])))
    coarse = float(bang_bang_time_s(dist - w, MODEL.coarse_v_mps[0], MODEL.coarse_a_mps2[0]))
    assert t == pytest.approx(coarse)
    assert t > float(bang_bang_time_s(dist, MODEL.fine_v_mps[0], MODEL.fine_a_mps2[0]))


def test_a_move_takes_the_longer_axis_time():
    tx = float(MODEL.move_time_s(np.array([0.05, 0.0])))
    ty = float(MODEL.move_time_s(np.array([0.0, 0.02])))
    assert float(MODEL.move_time_s(np.array([0.05, 0.02]))) == pytest.approx(max(tx, ty))


@settings(max_examples=50, deadline=None)
@given(targets_strategy)
def test_matrix_is_symmetric_zero_on_the_diagonal_and_grows_with_distance(points):
    t = np.asarray(points)
    cost = MODEL.matrix_s(t)
    np.testing.assert_array_equal(cost, cost.T)
    np.testing.assert_array_equal(np.diag(cost), 0.0)
    cheb = np.max(np.abs(t[:, None] - t[None]), axis=2)
    order = np.argsort(cheb[0], kind='stable')
    # Moves along one axis from target 0: farther never costs less.
    far = MODEL.move_time_s(np.stack([cheb[0][order], np.zeros(len(t))], axis=1))
    assert np.all(np.diff(far) >= 0.0)


def test_model_refuses_bad_limits():
    with pytest.raises(ValueError, match='fine_v_mps'):
        dataclasses.replace(MODEL, fine_v_mps=(0.0, 1.0))
    with pytest.raises(ValueError, match='field_m'):
        dataclasses.replace(MODEL, field_m=(-1.0, 0.0))


# ---------------------------------------------------------------------------- reordering

@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(targets_strategy)
def test_optimized_order_is_a_permutation_from_target_0_never_costlier_and_deterministic(
        points):
    t = np.asarray(points)
    order = optimized_order(t, MODEL)
    assert order[0] == 0
    np.testing.assert_array_equal(np.sort(order), np.arange(len(t)))
    cost = MODEL.matrix_s(t)
    assert path_cost_s(cost, order) <= path_cost_s(cost, np.arange(len(t)))
    np.testing.assert_array_equal(optimized_order(t, MODEL), order)


def test_optimized_order_finds_the_obvious_path():
    # Points on a line given out of order: the best open path from the left end runs along
    # the line.
    xs = np.array([0.0, 0.08, 0.02, 0.06, 0.04, 0.1])
    t = np.stack([xs, np.zeros_like(xs)], axis=1)
    order = optimized_order(t, MODEL)
    np.testing.assert_array_equal(xs[order], np.sort(xs))


def test_a_best_given_order_is_kept():
    xs = np.linspace(0.0, 0.1, 7)
    t = np.stack([xs, np.zeros_like(xs)], axis=1)
    np.testing.assert_array_equal(optimized_order(t, MODEL), np.arange(7))


def test_given_returns_the_pattern_itself():
    p = Pattern.from_points([(0.0, 0.0), (0.05, 0.0), (0.01, 0.0)])
    assert apply_visit_order(p, PLANT, GovernorConfig()) is p


def test_optimized_keeps_targets_dwell_and_file_index_together():
    pts = [(0.0, 0.0), (0.08, 0.0), (0.02, 0.0), (0.06, 0.0), (0.04, 0.0)]
    p = Pattern.from_points(pts, dwell_s=[0.0, 0.1, 0.2, 0.3, 0.4])
    q = apply_visit_order(p, PLANT, OPTIMIZED)
    np.testing.assert_array_equal(q.file_index, [0, 2, 4, 3, 1])
    np.testing.assert_array_equal(q.targets_m, p.targets_m[q.file_index])
    np.testing.assert_array_equal(q.dwell_s, p.dwell_s[q.file_index])
    assert not q.in_file_order
    # Applying it again (scenario, then governor) does not reorder a second time.
    assert apply_visit_order(q, PLANT, OPTIMIZED) is q


def test_shipped_random_pattern_gets_much_cheaper():
    from dualstage_sim.scenario import Scenario
    base = Scenario.defaults()
    scenario = dataclasses.replace(base, governor=OPTIMIZED)
    given_p = base.load_pattern(PATTERN_DIR / 'random.csv')
    opt = scenario.load_pattern(PATTERN_DIR / 'random.csv')
    assert given_p.in_file_order and not opt.in_file_order
    cost = MODEL.matrix_s(given_p.targets_m)
    assert path_cost_s(cost, opt.file_index) < path_cost_s(cost, np.arange(len(given_p)))
    np.testing.assert_array_equal(opt.targets_m, given_p.targets_m[opt.file_index])


# -------------------------------------------------------------------- pattern bookkeeping

def test_pattern_file_index_defaults_to_file_order_and_is_validated():
    p = Pattern.from_points([(0.0, 0.0), (0.01, 0.0), (0.02, 0.0)])
    np.testing.assert_array_equal(p.file_index, [0, 1, 2])
    assert p.in_file_order
    for bad in ([1, 0, 2], [0, 1, 1], [0, 1], [0.0, 1.0, 2.0]):
        with pytest.raises(PatternError, match='file_index'):
            Pattern(p.targets_m, p.dwell_s, 'x.csv', np.array(bad))


def test_reordered_refuses_orders_that_move_the_start_or_miss_a_target():
    p = Pattern.from_points([(0.0, 0.0), (0.01, 0.0), (0.02, 0.0)])
    for bad in ([1, 0, 2], [0, 2, 2], [0, 1]):
        with pytest.raises(PatternError, match='order'):
            p.reordered(bad)
    q = p.reordered([0, 2, 1]).reordered([0, 2, 1])
    np.testing.assert_array_equal(q.file_index, [0, 1, 2])


# ----------------------------------------------------------------------------- parameters

def test_unknown_visit_order_is_refused_at_load_naming_the_key(tmp_path):
    from dualstage_sim.scenario import Scenario
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    governor:\n      visit_order: shortest\n')
    with pytest.raises(ParamError, match='is not one of') as info:
        Scenario.from_yaml(path)
    assert str(path) in str(info.value) and 'visit_order' in str(info.value)
    with pytest.raises(ParamError, match='visit_order'):
        GovernorConfig(visit_order='random')


# ------------------------------------------------------------------ governor: file indices

def test_governor_plans_the_optimized_order_and_names_file_indices():
    pts = [(0.0, 0.0), (0.05, 0.0), (0.01, 0.0), (0.03, 0.0)]
    p = Pattern.from_points(pts)
    gov = Governor(PLANT, OPTIMIZED, p)
    np.testing.assert_array_equal(gov.pattern.file_index, [0, 2, 3, 1])
    reached = []
    for _ in range(2000):
        s = gov.step()
        reached += [e for e in s.events if e.kind == EventKind.TARGET_REACHED]
        if gov.finished:
            break
    assert gov.finished
    assert [e.target_index for e in reached] == [0, 2, 3, 1]
    # The cause names the file's index and the visit.
    assert 'target 2 (visit 1)' in reached[1].cause


# ------------------------------------------------------------------------- closed loop

@pytest.mark.slow
def test_optimized_closed_loop_reaches_every_target_with_every_limit_held(tmp_path):
    from dualstage_sim.closed_loop import run
    from dualstage_sim.metrics import RATIO_KEYS, target_arrivals
    from dualstage_sim.scenario import Scenario
    from dualstage_sim.trajectory import load_trajectory
    base = Scenario.from_yaml(PATTERN_DIR.parent / 'default.yaml')
    scenario = dataclasses.replace(base, governor=dataclasses.replace(
        base.governor, visit_order='optimized'))
    in_file = base.load_pattern(PATTERN_DIR / 'random.csv')
    # An in-memory pattern in file order: run() puts it in the governor's order itself.
    result = run(scenario, in_file, progress=False)
    m = result.metrics
    assert result.finished and not result.stalled
    assert m['points_reached'] == m['points_total'] == len(in_file)
    assert m['mpc_infeasible_steps'] == 0
    for key in RATIO_KEYS:
        assert m[key] <= 1.0, key
    traj = result.trajectory
    order = scenario.load_pattern(PATTERN_DIR / 'random.csv').file_index
    np.testing.assert_array_equal(traj.visit_order, order)
    assert not np.array_equal(order, np.arange(len(in_file)))
    np.testing.assert_array_equal(traj.targets_m, in_file.targets_m[order])
    # ref arrives on the targets in that order, and the events name them by file index.
    arrivals = target_arrivals(traj.ref_pos_m, traj.ref_acc_mps2, traj.targets_m, traj.tf_s)
    assert np.all(arrivals >= 0) and np.all(np.diff(arrivals) > 0)
    reached = [e.target_index for e in result.events if e.kind == EventKind.TARGET_REACHED]
    assert reached == list(order)
    # The order is kept in trajectory.npz.
    result.save(tmp_path)
    np.testing.assert_array_equal(load_trajectory(tmp_path).visit_order, order)


def test_report_lines_name_targets_by_file_index():
    from dualstage_sim.metrics import visit_lines

    class _Traj:          # the fields visit_lines reads
        tf_s, target_tol_m = 1e-3, 1e-5
        visit_order = np.array([0, 2, 1])
        targets_m = np.array([[0.0, 0.0], [0.002, 0.0], [0.001, 0.0]])
        ref_pos_m = np.array([[0.0, 0.0]] * 3 + [[0.002, 0.0]] * 3 + [[0.001, 0.0]] * 3)
        ref_acc_mps2 = np.zeros((9, 2))
        coarse_pos_m = ref_pos_m.copy()
        fine_pos_m = np.zeros((9, 2))

    t = _Traj()
    t.fine_pos_m[6:, 0] = 1e-3        # the beam is off the last target visited
    lines = visit_lines(t)
    assert lines[0].endswith(': 0 2 1')
    assert lines[1].endswith('(pattern file index): 1')


# ---------------------------------------------------------------------------- the graph

@pytest.mark.ros
@pytest.mark.slow
def test_lockstep_graph_plans_the_optimized_order_as_simulate_does(tmp_path):
    import rclpy

    from dualstage_sim.closed_loop import run
    from dualstage_sim.recording import trajectory_from_messages
    from dualstage_sim.scenario import Scenario
    from graph_harness import DEFAULT_PARAMS, IRREGULAR, run_graph_in_process
    params = tmp_path / 'optimized.yaml'
    text = Path(DEFAULT_PARAMS).read_text()
    assert 'visit_order: given ' in text
    params.write_text(text.replace('visit_order: given ', 'visit_order: optimized '))
    scenario = Scenario.from_yaml(params)
    pattern = scenario.load_pattern(IRREGULAR)      # 12 targets, dwells and a revisit
    assert not pattern.in_file_order
    offline = run(scenario, pattern, progress=False)
    rclpy.init()
    try:
        sim, received, _ = run_graph_in_process(params, IRREGULAR)
    finally:
        rclpy.try_shutdown()
    assert sim.status == 'finished'
    traj = trajectory_from_messages(scenario, pattern, received)
    for channel in ('torque_nm', 'ref_pos_m', 'coarse_pos_m', 'fine_pos_m'):
        np.testing.assert_allclose(getattr(traj, channel), getattr(offline.trajectory, channel),
                                   rtol=0, atol=1e-9, err_msg=channel)
    reached = [int(m.target_index) for topic, m in received
               if topic == '/dualstage/events' and m.kind == m.KIND_TARGET_REACHED]
    assert reached == [int(i) for i in pattern.file_index]
