"""Tests of Prop. 1 (exact per-vertex reachability), the box limits (5a) and eq. 19 (chord)."""

import itertools

from hypothesis import assume, given, settings, strategies as st

import numpy as np
import pytest
from scipy.optimize import linprog

from budget import examples
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.feasibility import (AxisFeasibilityModel, box_within_limits,
                                            ChainChecker, chord_deviation_m, chord_margins,
                                            reachable, ROW_WIDTH, vertex_input_intervals,
                                            Violation)

PLANT = PlantConfig.from_params({})
DP, DV = 0.003, 0.05


@pytest.fixture(scope='module')
def model():
    return AxisFeasibilityModel.from_plant(PLANT, 'x', DP, DV)


def follow(model, x, u):
    """Return A x + B u: where the dynamics take the box centre under torque u."""
    return model.a @ np.asarray(x) + model.b * u


def test_model_is_the_zoh_of_eq_3_with_the_tightened_stroke(model):
    c = PLANT.coarse.x
    assert model.u_max_nm == c.u_max_nm and model.stroke_m == c.stroke_m
    assert model.stroke_bound_m == pytest.approx(
        PLANT.fine.x.stroke_m - c.accel_bound_mps2 * PLANT.timing.ts_s ** 2 / 8
        - PLANT.fine.x.a_max_mps2 * PLANT.timing.tf_s ** 2 / 8)
    assert model.a[0, 0] == pytest.approx(1.0) and model.a[1, 0] == 0.0
    assert model.b[0] > 0 and model.b[1] > 0


def test_a_reference_that_follows_the_dynamics_is_reachable(model):
    x = np.array([0.1, 0.1])
    assert reachable(model, x, follow(model, x, 0.05))
    assert reachable(model, x, follow(model, x, -0.2))
    assert reachable(model, np.zeros(2), np.zeros(2))          # at rest it holds


def test_the_torque_limit_breaks_reachability(model):
    x = np.array([0.1, 0.1])
    # The corner (+dp, +dv) needs about 0.19 N m less torque than the centre to stay in the
    # next box (it would otherwise drift out by a12 dv), so the centre may use at most about
    # u_max - 0.19 N m.
    assert reachable(model, x, follow(model, x, 0.25))
    lo, hi = vertex_input_intervals(model, x, follow(model, x, 0.45))
    assert not reachable(model, x, follow(model, x, 0.45))
    assert (lo > hi).any() and (lo <= hi).any()                 # some vertices still fit


def test_a_reference_off_the_dynamics_by_micrometres_breaks_reachability(model):
    # Prop. 1 leaves a slack of only delta_vel (b/J) Ts^2 / 6 in the position row, measured
    # along the direction the input cannot compensate (about 52 um with these numbers).
    a = PLANT.coarse.x
    slack = DV * (a.damping_nspm / a.inertia_kg) * PLANT.timing.ts_s ** 2 / 6
    x = np.array([0.05, 0.02])
    nxt = follow(model, x, 0.1)
    shift = np.array([1.0, 0.0])
    assert reachable(model, x, nxt + 0.5 * slack * shift)
    assert reachable(model, x, nxt - 0.5 * slack * shift)
    assert not reachable(model, x, nxt + 1.5 * slack * shift)
    assert not reachable(model, x, nxt - 1.5 * slack * shift)


def test_vertex_intervals_by_hand_at_rest(model):
    (a11, a12), (_, a22) = model.a
    bp, bv = model.b
    lo, hi = vertex_input_intervals(model, np.zeros(2), np.zeros(2))
    for i, (sp, sv) in enumerate(itertools.product((1, -1), (1, -1))):
        free_p = a11 * sp * DP + a12 * sv * DV
        free_v = a22 * sv * DV
        want_lo = max(-model.u_max_nm, (-DP - free_p) / bp, (-DV - free_v) / bv)
        want_hi = min(model.u_max_nm, (DP - free_p) / bp, (DV - free_v) / bv)
        assert lo[i] == pytest.approx(want_lo, rel=1e-12)
        assert hi[i] == pytest.approx(want_hi, rel=1e-12)


def lp_reachable(model, x_prev, x_next, dv_prev=DV, dv_next=DV):
    """Return True if every vertex has an admissible u into the next box (an LP each)."""
    half = np.array([DP, dv_next])
    for v in model.vertices(x_prev, dv_prev):
        free = model.a @ v
        a_ub = np.concatenate([model.b, -model.b])[:, None]
        b_ub = np.concatenate([x_next + half - free, -(x_next - half - free)])
        res = linprog(np.zeros(1), A_ub=a_ub, b_ub=b_ub,
                      bounds=[(-model.u_max_nm, model.u_max_nm)], method='highs')
        if res.status != 0:
            return False
    return True


@settings(derandomize=True, max_examples=examples(120, 20), deadline=None)
@given(p=st.floats(-0.2, 0.2), v=st.floats(-0.5, 0.5), u=st.floats(-0.6, 0.6),
       ep=st.floats(-2e-5, 2e-5), ev=st.floats(-2e-3, 2e-3))
def test_vertex_test_agrees_with_linear_programming(model, p, v, u, ep, ev):
    x = np.array([p, v])
    nxt = follow(model, x, u) + np.array([ep, ev])
    lo, hi = vertex_input_intervals(model, x, nxt)
    assume(np.all(np.abs(hi - lo) > 1e-9))                 # away from the exact boundary
    assert reachable(model, x, nxt) == lp_reachable(model, x, nxt)


def test_box_limits(model):
    assert box_within_limits(model, np.array([0.25 - DP, 0.95 - DV]))
    assert not box_within_limits(model, np.array([0.25 - DP + 1e-6, 0.0]))
    assert not box_within_limits(model, np.array([0.0, -(0.95 - DV) - 1e-6]))


@settings(derandomize=True, max_examples=examples(120, 20), deadline=None)
@given(p=st.floats(-0.2, 0.2), v=st.floats(-0.5, 0.5), u=st.floats(-0.6, 0.6),
       ep=st.floats(-2e-5, 2e-5), ev=st.floats(-2e-3, 2e-3), dv0=st.floats(0.01, 0.15),
       dv1=st.floats(0.01, 0.15))
def test_boxes_of_different_sizes_agree_with_linear_programming(model, p, v, u, ep, ev, dv0,
                                                                dv1):
    x = np.array([p, v])
    nxt = follow(model, x, u) + np.array([ep, ev])
    lo, hi = vertex_input_intervals(model, x, nxt, dv0, dv1)
    assume(np.all(np.abs(hi - lo) > 1e-9))
    assert reachable(model, x, nxt, dv0, dv1) == lp_reachable(model, x, nxt, dv0, dv1)


def test_a_box_grows_more_easily_than_it_shrinks(model):
    # From rest, a larger next box is easier to hit: growing is free, shrinking costs torque.
    x = np.zeros(2)
    assert reachable(model, x, x, DV, 3 * DV)
    assert not reachable(model, x, x, 3 * DV, DV / 3)


def test_chord_deviation_by_hand():
    # period of 4 samples from 0 to 4 (end): a ramp is on its chord, a bump is not
    ramp = np.array([[0.0, 1.0, 2.0, 3.0]])
    assert chord_deviation_m(ramp, np.array([4.0])) == pytest.approx([0.0], abs=1e-15)
    bump = np.array([[0.0, 1.5, 2.0, 3.0], [1.0, 1.0, 0.2, 1.0]])
    np.testing.assert_allclose(chord_deviation_m(bump, np.array([4.0, 1.0])), [0.5, 0.8])


def test_chord_margins_by_hand():
    m = chord_margins(0.004, -0.002, 0.0005, 0.001, 0.001, DP, 0.01)
    np.testing.assert_allclose(m, [0.01 - (0.0035 + DP + 0.001),
                                   0.01 - (0.003 + DP + 0.001)], atol=1e-15)
    # each end can fail on its own
    assert chord_margins(0.009, 0.0, 0.0, 0.0, 0.0, DP, 0.01)[0] < 0
    assert chord_margins(0.0, 0.009, 0.0, 0.0, 0.0, DP, 0.01)[1] < 0
    assert np.all(chord_margins(0.0, 0.0, 0.0, 0.0, 0.01 - DP, DP, 0.01) == 0.0)


def blank_rows(n, dv=DV):
    """Return n chain rows at rest at the origin with boxes of delta_vel dv."""
    rows = np.zeros((n, ROW_WIDTH))
    rows[:, 12:14] = dv
    return rows


def per_step_ok(models, rows):
    """Check a chain step by step with the per-vertex functions and the chord margins."""
    for r0, r1 in zip(rows[:-1], rows[1:]):
        for ax, m in enumerate(models):
            x0 = np.array([r0[ax], r0[2 + ax]])
            x1 = np.array([r1[ax], r1[2 + ax]])
            if not (reachable(m, x0, x1, r0[12 + ax], r1[12 + ax])
                    and box_within_limits(m, x1, r1[12 + ax])):
                return False
            if np.any(chord_margins(r0[8 + ax], r1[8 + ax], x0[0], x1[0], r1[10 + ax],
                                    m.delta_pos_m, m.stroke_bound_m) < 0):
                return False
    return True


def chain_margin(models, rows):
    """Return the smallest distance of any condition to its boundary (for assume)."""
    out = []
    for r0, r1 in zip(rows[:-1], rows[1:]):
        for ax, m in enumerate(models):
            x0 = np.array([r0[ax], r0[2 + ax]])
            x1 = np.array([r1[ax], r1[2 + ax]])
            lo, hi = vertex_input_intervals(m, x0, x1, r0[12 + ax], r1[12 + ax])
            out.append(np.min(np.abs(hi - lo)) * m.b[0])
            out += list(np.abs(chord_margins(r0[8 + ax], r1[8 + ax], x0[0], x1[0],
                                             r1[10 + ax], m.delta_pos_m, m.stroke_bound_m)))
            out.append(abs(abs(x1[0]) + m.delta_pos_m - m.stroke_m))
            out.append(abs(abs(x1[1]) + r1[12 + ax] - m.v_max_mps))
    return min(out)


@settings(derandomize=True, max_examples=examples(150, 20), deadline=None)
@given(data=st.data())
def test_chain_checker_agrees_with_the_per_vertex_test(data):
    damping = data.draw(st.floats(5.0, 400.0))
    plant = PlantConfig.from_params({'coarse.x.damping_nspm': damping,
                                     'coarse.y.inertia_kg': data.draw(st.floats(10.0, 60.0))})
    models = tuple(AxisFeasibilityModel.from_plant(plant, a, data.draw(st.floats(5e-4, 4e-3)),
                                                   data.draw(st.floats(0.01, 0.1)))
                   for a in ('x', 'y'))
    n = data.draw(st.integers(1, 3))
    rows = np.zeros((n + 1, ROW_WIDTH))
    rows[0, :4] = [data.draw(st.floats(-0.2, 0.2)) for _ in range(2)] + \
        [data.draw(st.floats(-0.3, 0.3)) for _ in range(2)]
    rows[:, 12:14] = [[m.delta_vel_mps * data.draw(st.floats(0.5, 2.0)) for m in models]
                      for _ in range(n + 1)]
    for i in range(1, n + 1):
        for ax, m in enumerate(models):
            x = follow(m, rows[i - 1, [ax, 2 + ax]], data.draw(st.floats(-0.4, 0.4)))
            # Perturb off the dynamics by about the slack of Prop. 1 (see above).
            slack = m.delta_vel_mps * (1.0 - m.a[1, 1]) / plant.timing.ts_s \
                * plant.timing.ts_s ** 2 / 6
            x += [data.draw(st.floats(-0.8, 0.8)) * slack,
                  data.draw(st.floats(-0.8, 0.8)) * slack * m.b[1] / m.b[0]]
            rows[i, ax], rows[i, 2 + ax] = x
            rows[i, 8 + ax] = x[0] + data.draw(st.floats(-0.009, 0.009))
            rows[i, 10 + ax] = data.draw(st.floats(0.0, 0.004))
    rows[0, 8:10] = rows[0, 0:2] + [data.draw(st.floats(-0.009, 0.009)) for _ in range(2)]
    checker = ChainChecker(models)
    assume(chain_margin(models, rows) > 1e-10)
    assert checker.feasible(rows) == per_step_ok(models, rows)


def test_chain_checker_names_the_first_failure(model):
    models = (model, AxisFeasibilityModel.from_plant(PLANT, 'y', DP, DV))
    checker = ChainChecker(models)
    rows = blank_rows(4)
    assert checker.first_violation(rows) is None                # at rest everything holds
    # ref(2) of y 0.1 mm beyond what eq. 19 allows around ys_bar = 0: |ref| + dp <= d; it is
    # the end of period 2 and the start of period 3.
    bad = rows.copy()
    bad[2, 8 + 1] = -(models[1].stroke_bound_m - DP) - 1e-4
    assert checker.first_violation(bad) == (2, 1, Violation.REF_END)
    bad[2, 8 + 1] += 2e-4                                       # 0.1 mm inside: holds
    assert checker.first_violation(bad) is None
    # the chord deviation of period 3 eats the room at both of its ends: its start first
    bad[3, 10 + 1] = 1.5e-4
    assert checker.first_violation(bad) == (3, 1, Violation.REF_START)
    bad = rows.copy()
    bad[3, 10] = models[0].stroke_bound_m - DP + 1e-9           # at ref = ys_bar: w alone
    assert checker.first_violation(bad) == (3, 0, Violation.REF_START)
    bad[3, 10] -= 2e-9
    assert checker.first_violation(bad) is None
    # A position jump of the box at rest: the tightest vertex (-dp, -dv) of box(m-1) can
    # reach box(m) = box(jump, 0) iff jump <= dv (B_pos (1 + A_vel,vel) / B_vel - A_pos,vel)
    # (its position-row lower bound on u against its velocity-row upper bound).
    (_, a12), (_, a22) = model.a
    slack = DV * (model.b[0] * (1.0 + a22) / model.b[1] - a12)
    assert slack > 0.0
    for factor, want in ((0.5, None), (1.5, (3, 0, Violation.REACH))):
        bad = rows.copy()
        bad[3, 0] = factor * slack                              # x jumps at step 3
        bad[3, 8] = factor * slack                              # ref there too: eq. 19 holds
        assert checker.first_violation(bad) == want
        assert reachable(model, np.zeros(2), bad[3, [0, 2]]) == (want is None)
    bad = rows.copy()
    bad[1, 2] = 0.95                                            # x box faster than v_max
    assert checker.first_violation(bad)[2] in (Violation.REACH, Violation.SPEED)
    bad = rows.copy()
    bad[1, 2], bad[1:, 12] = 0.9, 0.06                          # box edge past v_max
    assert checker.first_violation(bad)[2] in (Violation.REACH, Violation.SPEED)
