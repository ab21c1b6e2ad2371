"""Tests of QP (25): row merging, condensed (eq. 26) and sparse forms (dualstage_mpc.qp)."""

import dataclasses

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from dualstage_common.horizon import AxisHorizon
from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_common.coarse_model import discretize
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.qp import CoarseQp, merge_bounds

AXIS = CoarseAxisConfig()
TS_S = 0.025
CFG = MpcConfig()


def simulate(a, b, x0, u_nm):
    """Return x(0..N), (N+1, 2), by stepping eq. 4a one step at a time."""
    x = [np.asarray(x0, dtype=float)]
    for u in u_nm:
        x.append(a @ x[-1] + b * u)
    return np.array(x)


def cost_21(x, u_nm, ys_bar, cfg):
    """Return J (21) summed term by term."""
    total = 0.0
    for i in range(1, len(x)):
        total += cfg.q1 * (ys_bar[i - 1] - x[i, 0]) ** 2 + cfg.q2 * x[i, 1] ** 2
        total += cfg.r * u_nm[i - 1] ** 2
    return total


def rows_25_hold(axis, horizon, i, y_m, v_mps):
    """Return True if y, v at instant k+i (i = 1..N) satisfy every row (25e-25j), unmerged."""
    n = horizon.horizon_n
    d = horizon.stroke_bound_m
    ok = abs(y_m) <= axis.stroke_m and abs(v_mps) <= axis.v_max_mps          # (25e)
    for ref in (horizon.ref_max_m[i - 1], horizon.ref_max_m[i],              # (25f, 25g)
                horizon.ref_min_m[i - 1], horizon.ref_min_m[i]):             # (25h, 25i)
        ok = ok and abs(y_m - ref) <= d
    if i == n:                                                                # (25j)
        ok = ok and abs(y_m - horizon.terminal[0]) <= horizon.delta_pos_m
        ok = ok and abs(v_mps - horizon.terminal[1]) <= horizon.delta_vel_mps
    return ok


def random_horizon(rng, n, spread_m=0.004, d_m=0.008):
    """Return a horizon with bounds scattered around a random smooth path."""
    path = np.cumsum(rng.uniform(-0.003, 0.003, n + 2)) + rng.uniform(-0.05, 0.05)
    rmax = path[1:] + rng.uniform(0.0, spread_m, n + 1)
    rmin = path[1:] - rng.uniform(0.0, spread_m, n + 1)
    return AxisHorizon(ys_bar_m=path[1:n + 1] + rng.uniform(-0.002, 0.002, n),
                       ref_max_m=rmax, ref_min_m=rmin,
                       terminal=np.array([path[n], rng.uniform(-0.1, 0.1)]),
                       delta_pos_m=0.003, delta_vel_mps=0.05, stroke_bound_m=d_m)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 6),
       d_m=st.floats(0.001, 0.02), spread_m=st.floats(0.0, 0.02), swap=st.booleans(),
       edge=st.booleans())
def test_merged_interval_is_exactly_the_rows_of_25(seed, n, d_m, spread_m, swap, edge):
    rng = np.random.default_rng(seed)
    h = random_horizon(rng, n, spread_m, d_m)
    if swap:   # ref_min above ref_max: the merge must still be exact
        h = dataclasses.replace(h, ref_max_m=h.ref_min_m, ref_min_m=h.ref_max_m)
    if edge:   # positions near the stroke: (25e) binds
        h = dataclasses.replace(h, ref_max_m=h.ref_max_m + 0.24, ref_min_m=h.ref_min_m + 0.24,
                                terminal=h.terminal + [0.24, 0.9])
    p = merge_bounds(AXIS, h, np.zeros(2))
    for i in range(1, n + 1):
        lo_y, hi_y = p.pos_lo_m[i - 1], p.pos_hi_m[i - 1]
        lo_v, hi_v = p.vel_lo_mps[i - 1], p.vel_hi_mps[i - 1]
        # every candidate boundary of every row, nudged to both sides by 1e-12 (far above the
        # rounding of lo/hi, ~1e-17 m), plus random points
        ys = [r + s * d_m for r in (*h.ref_max_m[i - 1:i + 1], *h.ref_min_m[i - 1:i + 1])
              for s in (-1, 1)] + [AXIS.stroke_m, -AXIS.stroke_m,
                                   h.terminal[0] + h.delta_pos_m, h.terminal[0] - h.delta_pos_m]
        ys = [y + e for y in ys for e in (-1e-12, 1e-12)] + list(rng.uniform(-0.3, 0.3, 20))
        vs = [h.terminal[1] + h.delta_vel_mps, h.terminal[1] - h.delta_vel_mps,
              AXIS.v_max_mps, -AXIS.v_max_mps]
        vs = [v + e for v in vs for e in (-1e-12, 1e-12)] + list(rng.uniform(-1, 1, 10))
        for y in ys:
            for v in vs:
                merged = lo_y <= y <= hi_y and lo_v <= v <= hi_v
                assert merged == rows_25_hold(AXIS, h, i, y, v), (i, y, v)


def rows_chord_hold(axis, horizon, i, y_m, v_mps):
    """Return True if y, v at instant k+i satisfy (25e), the chord rows and (25j), unmerged."""
    n = horizon.horizon_n
    room = horizon.stroke_bound_m - max(horizon.chord_dev_m[i - 1], horizon.chord_dev_m[i])
    ok = abs(y_m) <= axis.stroke_m and abs(v_mps) <= axis.v_max_mps          # (25e)
    ok = ok and abs(y_m - horizon.ref_pos_m[i - 1]) <= room                   # chord rows
    if i == n:                                                                # (25j)
        ok = ok and abs(y_m - horizon.terminal[0]) <= horizon.delta_pos_m
        ok = ok and abs(v_mps - horizon.terminal[1]) <= horizon.delta_vel_mps
    return ok


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 6), d_m=st.floats(0.001, 0.02),
       w_m=st.floats(0.0, 0.01))
def test_chord_rows_merge_exactly(seed, n, d_m, w_m):
    rng = np.random.default_rng(seed)
    h = random_horizon(rng, n, 0.004, d_m)
    h = dataclasses.replace(h, ref_pos_m=h.ys_bar_m + rng.uniform(-0.004, 0.004, n),
                            chord_dev_m=rng.uniform(0.0, w_m, n + 1))
    assert h.chord_form
    p = merge_bounds(AXIS, h, np.zeros(2))
    room = d_m - np.maximum(h.chord_dev_m[:-1], h.chord_dev_m[1:])
    for i in range(1, n + 1):
        lo_y, hi_y = p.pos_lo_m[i - 1], p.pos_hi_m[i - 1]
        lo_v, hi_v = p.vel_lo_mps[i - 1], p.vel_hi_mps[i - 1]
        r = h.ref_pos_m[i - 1]
        ys = [r - room[i - 1], r + room[i - 1], h.terminal[0] + h.delta_pos_m,
              h.terminal[0] - h.delta_pos_m]
        ys = [y + e for y in ys for e in (-1e-12, 1e-12)] + list(rng.uniform(-0.3, 0.3, 20))
        vs = [h.terminal[1] + h.delta_vel_mps, h.terminal[1] - h.delta_vel_mps]
        vs = [v + e for v in vs for e in (-1e-12, 1e-12)] + list(rng.uniform(-1, 1, 6))
        for y in ys:
            for v in vs:
                merged = lo_y <= y <= hi_y and lo_v <= v <= hi_v
                assert merged == rows_chord_hold(AXIS, h, i, y, v), (i, y, v)
    # the chord rows ignore ref_max/ref_min: moving them changes nothing
    q = merge_bounds(AXIS, dataclasses.replace(h, ref_max_m=h.ref_max_m + 1.0), np.zeros(2))
    np.testing.assert_array_equal(p.theta, q.theta)


def test_chord_rows_need_matching_lengths():
    rng = np.random.default_rng(3)
    h = random_horizon(rng, 4)
    bad = dataclasses.replace(h, ref_pos_m=np.zeros(4), chord_dev_m=np.zeros(4))
    with pytest.raises(ValueError, match='chord_dev_m'):
        merge_bounds(AXIS, bad, np.zeros(2))


def test_empty_interval_is_detected():
    rng = np.random.default_rng(1)
    h = random_horizon(rng, 5, spread_m=0.001, d_m=0.008)
    assert not merge_bounds(AXIS, h, np.zeros(2)).has_empty_row()
    rmax = h.ref_max_m.copy()
    rmax[3] = h.ref_min_m[3] + 0.0161       # ref spread of period k+4 > 2 d: no y fits
    p = merge_bounds(AXIS, dataclasses.replace(h, ref_max_m=rmax), np.zeros(2))
    assert p.has_empty_row()
    # rows of instants k+3 and k+4 (position block starts at N) use period k+4
    np.testing.assert_array_equal(p.empty_rows(), [5 + 2, 5 + 3])


@pytest.mark.parametrize('field,value', [('terminal', np.array([np.nan, 0.0])),
                                         ('delta_pos_m', np.nan), ('delta_vel_mps', np.inf),
                                         ('stroke_bound_m', np.nan),
                                         ('ys_bar_m', np.array([0.0, np.nan, 0.0]))])
def test_non_finite_data_is_flagged(field, value):
    h = random_horizon(np.random.default_rng(2), 3)
    assert merge_bounds(AXIS, h, np.zeros(2)).finite()
    assert not merge_bounds(AXIS, dataclasses.replace(h, **{field: value}), np.zeros(2)).finite()
    assert not merge_bounds(AXIS, h, np.array([0.0, np.nan])).finite()


def test_bad_shapes_raise():
    a, b = discretize(AXIS, TS_S)
    qp = CoarseQp(a, b, 4, AXIS, CFG)
    h = random_horizon(np.random.default_rng(3), 4)
    with pytest.raises(ValueError):
        qp.parameters(np.zeros(2), dataclasses.replace(h, ref_max_m=h.ref_max_m[:-1]))
    with pytest.raises(ValueError):
        qp.parameters(np.zeros(2), dataclasses.replace(h, ys_bar_m=h.ys_bar_m[:-1]))
    with pytest.raises(ValueError):
        CoarseQp(a, b, 0, AXIS, CFG)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 30))
def test_condensed_and_parametric_forms_match_eq_21_and_25(seed, n):
    rng = np.random.default_rng(seed)
    a, b = discretize(AXIS, TS_S)
    qp = CoarseQp(a, b, n, AXIS, CFG)
    h = random_horizon(rng, n)
    x0 = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5)])
    p = qp.parameters(x0, h)
    u = rng.uniform(-1.0, 1.0, n) * AXIS.u_max_nm
    un = u / AXIS.u_max_nm
    x = simulate(a, b, x0, u)
    j = cost_21(x, u, h.ys_bar_m, CFG)
    np.testing.assert_allclose(qp.predict(x0, u), x, rtol=1e-12, atol=1e-14)
    j_cond = 0.5 * un @ qp.hess @ un + qp.linear_term(p) @ un + qp.cost_constant(p)
    assert j_cond == pytest.approx(j, rel=1e-9, abs=1e-9)
    assert qp.cost(p, u) == pytest.approx(j, rel=1e-12, abs=1e-12)
    # eq. 26 with theta
    m = qp.parametric_form()
    theta = p.theta
    j26 = 0.5 * un @ m['Q_p'] @ un + theta @ m['C_p'].T @ un + 0.5 * theta @ m['Omega_p'] @ theta
    assert j26 == pytest.approx(j, rel=1e-9, abs=1e-9)
    rows = np.concatenate((un, x[1:, 0] / AXIS.stroke_m, x[1:, 1] / AXIS.v_max_mps))
    lo = np.concatenate((-np.ones(n), p.pos_lo_m / AXIS.stroke_m, p.vel_lo_mps / AXIS.v_max_mps))
    hi = np.concatenate((np.ones(n), p.pos_hi_m / AXIS.stroke_m, p.vel_hi_mps / AXIS.v_max_mps))
    lhs = m['G_p'] @ un - m['S_p'] @ theta - m['W_p']
    np.testing.assert_allclose(lhs, np.concatenate((rows - hi, lo - rows)), atol=1e-12)
    np.testing.assert_allclose(qp.violation(p, u),
                               np.maximum(np.maximum(lo - rows, rows - hi), 0.0), atol=1e-12)
    plan_x, cost, worst = qp.evaluate(p, u)
    np.testing.assert_allclose(plan_x, x, rtol=1e-12, atol=1e-14)
    assert cost == pytest.approx(j, rel=1e-12)
    assert worst == pytest.approx(max(0.0, np.max(lo - rows), np.max(rows - hi)), abs=1e-12)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 30))
def test_sparse_form_matches_eq_21_and_the_dynamics(seed, n):
    rng = np.random.default_rng(seed)
    a, b = discretize(AXIS, TS_S)
    qp = CoarseQp(a, b, n, AXIS, CFG)
    h = random_horizon(rng, n)
    x0 = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5)])
    p = qp.parameters(x0, h)
    u = rng.uniform(-1.0, 1.0, n) * AXIS.u_max_nm
    x = simulate(a, b, x0, u)
    p_mat, a_mat = qp.sparse_matrices()
    q = np.zeros(3 * n)
    lo = np.zeros(5 * n)
    hi = np.zeros(5 * n)
    lo[2 * n:3 * n], hi[2 * n:3 * n] = -1.0, 1.0
    qp.sparse_vectors(p, q, lo, hi)
    scale = np.array([AXIS.stroke_m, AXIS.v_max_mps])
    z = np.concatenate((u / AXIS.u_max_nm, (x[1:] / scale).ravel()))
    j = 0.5 * z @ (p_mat @ z) + q @ z + qp.sparse_cost_constant(p)
    assert j == pytest.approx(cost_21(x, u, h.ys_bar_m, CFG), rel=1e-9, abs=1e-9)
    az = a_mat @ z
    np.testing.assert_allclose(az[:2 * n], lo[:2 * n], atol=1e-12)     # dynamics rows
    np.testing.assert_array_equal(lo[:2 * n], hi[:2 * n])
    np.testing.assert_allclose(az[2 * n:], z, atol=0.0)                  # box rows = z
    expected_lo = np.column_stack((p.pos_lo_m / AXIS.stroke_m, p.vel_lo_mps / AXIS.v_max_mps))
    np.testing.assert_allclose(lo[3 * n:], expected_lo.ravel(), rtol=1e-15)
    expected_hi = np.column_stack((p.pos_hi_m / AXIS.stroke_m, p.vel_hi_mps / AXIS.v_max_mps))
    np.testing.assert_allclose(hi[3 * n:], expected_hi.ravel(), rtol=1e-15)


def test_violation_reports_the_row_and_its_amount():
    a, b = discretize(AXIS, TS_S)
    n = 5
    qp = CoarseQp(a, b, n, AXIS, CFG)
    x0 = np.zeros(2)
    h = AxisHorizon(ys_bar_m=np.zeros(n), ref_max_m=np.zeros(n + 1), ref_min_m=np.zeros(n + 1),
                    terminal=np.zeros(2), delta_pos_m=0.01, delta_vel_mps=0.5,
                    stroke_bound_m=0.005)
    p = qp.parameters(x0, h)
    assert np.all(qp.violation(p, np.zeros(n)) == 0.0)
    u = np.zeros(n)
    u[0] = 0.5       # full torque: y(k+2) = 0.0194 m > d = 5 mm
    x = simulate(a, b, x0, u)
    viol = qp.violation(p, u)
    expected = np.maximum(x[1:, 0] - 0.005, 0.0) / AXIS.stroke_m
    np.testing.assert_allclose(viol[n:2 * n], expected, rtol=1e-12)
    assert viol[n + 1] > 0.0
    # the terminal velocity box: |v(k+N) - 0| <= 0.5 m/s is met, the speed rows too
    assert np.all(viol[2 * n:] == 0.0)
    assert np.all(viol[:n] == 0.0)
