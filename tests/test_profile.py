"""Tests of the bang-bang sub-trajectories of ref (eq. 8-9)."""

import math

from hypothesis import given, settings, strategies as st

import numpy as np
import pytest

from budget import examples
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.profile import (_tick_aligned_phases, bang_bang_times, move_phases,
                                        nominal_reference, plan_reference, ref_limits,
                                        RefCursor, Route, stopping_plan)

TF = 1e-3


def integrate(s0, v0, phases):
    """Return the (s, v) after each phase, by exact constant-acceleration steps."""
    out = []
    s, v = s0, v0
    for dur, acc in phases:
        s += v * dur + 0.5 * acc * dur * dur
        v += acc * dur
        out.append((s, v))
    return out


@pytest.mark.parametrize('d, v, a, expected', [
    (1.0, 1.0, 1.0, (1.0, 1.0, 2.0)),      # on the boundary d = v^2 / a: triangular
    (0.5, 1.0, 2.0, (0.5, 0.5, 1.0)),      # triangular
    (4.0, 1.0, 1.0, (1.0, 4.0, 5.0)),      # trapezoidal
    (2.0, 1.0, 2.0, (0.5, 2.0, 2.5)),      # trapezoidal
    (0.0, 1.0, 1.0, (0.0, 0.0, 0.0)),
])
def test_eq_8_by_hand(d, v, a, expected):
    assert bang_bang_times(d, v, a) == pytest.approx(expected, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize('d', [1e-4, 0.01, 0.03, 0.047, 0.2])
def test_move_from_rest_has_the_times_of_eq_8(d):
    v, a = 2.05, 88.9                       # the default ref limits; v^2/a = 0.0473 m
    phases = move_phases(0.0, 0.0, d, v, a, a)
    t = np.cumsum([p[0] for p in phases])
    t1, t2, t3 = bang_bang_times(d, v, a)
    if d <= v * v / a:                      # triangular: accelerate then brake
        assert len(phases) == 2
        np.testing.assert_allclose(t, [t1, t3], rtol=1e-12)
    else:                                   # trapezoidal: accelerate, cruise at v, brake
        assert len(phases) == 3
        np.testing.assert_allclose(t, [t1, t2, t3], rtol=1e-12)
    assert [p[1] for p in phases] == [a] + ([0.0] if len(phases) == 3 else []) + [-a]
    s, v_end = integrate(0.0, 0.0, phases)[-1]
    assert s == pytest.approx(d, rel=1e-12)
    assert abs(v_end) < 1e-12


@settings(derandomize=True, max_examples=examples(300, 50), deadline=None)
@given(s0=st.floats(-0.1, 0.1), v0=st.floats(-1.0, 1.0), goal=st.floats(-0.1, 0.1),
       v_lim=st.floats(0.01, 3.0), a_acc=st.floats(0.1, 100.0), a_ratio=st.floats(1.0, 10.0),
       a_slow=st.sampled_from([0.0, 1e9]))
def test_any_start_ends_on_goal_at_rest_within_limits(s0, v0, goal, v_lim, a_acc, a_ratio,
                                                      a_slow):
    a_dec_max = a_acc * a_ratio
    phases = move_phases(s0, v0, goal, v_lim, a_acc, a_dec_max, a_slow)
    assert all(dur > 0.0 for dur, _ in phases)
    assert all(abs(acc) <= a_dec_max for _, acc in phases)
    states = integrate(s0, v0, phases)
    s_end, v_end = states[-1] if states else (s0, v0)
    scale = max(1.0, abs(goal), abs(s0), v0 * v0 / a_dec_max)
    assert s_end == pytest.approx(goal, abs=1e-9 * scale)
    assert abs(v_end) <= 1e-9 * max(1.0, abs(v0))
    # The speed never exceeds the larger of the start speed and the limit (phase ends are
    # where the speed is extreme under constant acceleration).
    assert all(abs(v) <= max(abs(v0), v_lim) * (1 + 1e-12) for _, v in states)
    # Speeding up happens at a_acc only.
    v = v0
    for (dur, acc), (_, v_next) in zip(phases, states):
        if abs(v_next) > abs(v) + 1e-12:
            assert abs(acc) == pytest.approx(a_acc, rel=1e-12)
        v = v_next


def test_start_above_the_limit_slows_down_first():
    phases = move_phases(0.0, 1.0, 0.3, 0.5, 2.0, 20.0)
    assert phases[0][1] < 0.0               # slows to the new limit, then cruises, brakes
    assert integrate(0.0, 1.0, phases)[0][1] == pytest.approx(0.5, rel=1e-12)
    fast = move_phases(0.0, 1.0, 0.3, 0.5, 2.0, 20.0, a_slow_mps2=20.0)
    assert fast[0] == pytest.approx(((1.0 - 0.5) / 20.0, -20.0))


def test_too_fast_to_stop_overshoots_and_comes_back():
    phases = move_phases(0.0, 2.0, 0.1, 3.0, 1.0, 10.0)     # braking needs 0.2 m > 0.1 m
    assert phases[0] == pytest.approx((0.2, -10.0))
    s_end, v_end = integrate(0.0, 2.0, phases)[-1]
    assert s_end == pytest.approx(0.1, abs=1e-12)
    assert abs(v_end) < 1e-12


def sample_all(plan, t_end):
    t = np.arange(1, int(round(t_end / TF)) + 1) * TF
    return (t,) + plan.sample(t)


def test_nominal_reference_visits_targets_at_rest_and_holds_the_dwell():
    plant = PlantConfig.from_params({})
    v_ref, a_ref = ref_limits(plant)
    targets = np.array([[0.0, 0.0], [0.03, 0.0], [0.03, 0.01], [0.0, 0.01], [0.05, -0.02]])
    dwell = np.array([0.0, 0.02, 0.0, 0.013, 0.01])
    route = Route.build(targets, dwell, v_ref, a_ref)
    plan, arrivals = nominal_reference(route)
    assert [j for _, j in arrivals] == list(range(len(targets)))
    t, pos, vel, acc = sample_all(plan, arrivals[-1][0] + 0.05)
    assert np.all(np.abs(vel) <= v_ref * (1 + 1e-12))
    assert np.all(np.abs(acc) <= a_ref * (1 + 1e-12))
    for t_arr, j in arrivals[1:]:
        held = (t >= t_arr) & (t <= t_arr + dwell[j])
        assert held.any() or dwell[j] < TF
        np.testing.assert_array_equal(pos[held], np.broadcast_to(targets[j], pos[held].shape))
        assert not vel[held].any()
        # Just before the arrival the reference comes in slowly: zero velocity at the target.
        before = (t < t_arr) & (t > t_arr - 2 * TF)
        assert np.all(np.abs(vel[before]) <= a_ref * 2 * TF + 1e-12)
    # Eq. 9: every move lasts the eq. 8 time of its larger axis distance.
    t_prev = arrivals[0][0]
    for (t_arr, j) in arrivals[1:]:
        start = t_prev + (dwell[j - 1] if j - 1 > 0 else dwell[0])
        d = np.max(np.abs(targets[j] - targets[j - 1]))
        assert t_arr - start == pytest.approx(bang_bang_times(d, v_ref[0], a_ref[0])[2],
                                              rel=1e-9)
        t_prev = t_arr


def test_both_axes_arrive_together_within_their_own_limits():
    v_ref, a_ref = np.array([2.0, 0.5]), np.array([80.0, 10.0])    # y much weaker than x
    route = Route.build(np.array([[0.0, 0.0], [0.04, 0.03]]), np.zeros(2), v_ref, a_ref)
    plan, arrivals = nominal_reference(route)
    t, pos, vel, acc = sample_all(plan, arrivals[-1][0] + 0.01)
    assert np.all(np.abs(vel) <= v_ref * (1 + 1e-12))
    assert np.all(np.abs(acc) <= a_ref * (1 + 1e-12))
    # Straight line: y / x constant along the move, so both reach the target together.
    moving = (pos[:, 0] > 1e-6) & (t < arrivals[-1][0])
    np.testing.assert_allclose(pos[moving, 1] / pos[moving, 0], 0.75, rtol=1e-9)
    assert np.abs(acc[:, 1]).max() == pytest.approx(10.0, rel=1e-12)   # y is the binding axis


def test_a_plan_from_a_moving_state_is_continuous_with_it():
    plant = PlantConfig.from_params({})
    v_ref, a_ref = ref_limits(plant)
    route = Route.build(np.array([[0.0, 0.0], [0.03, 0.0]]), np.zeros(2), v_ref, a_ref)
    start = RefCursor(1, 0.012, 0.4, False, 0.0)
    for scale in (1.0, 0.1, 0.01):
        for shed in (False, True):
            plan, end, _ = plan_reference(start, route, scale, 0.005, shed)
            assert not end.arrived
            pos, vel, _ = plan.sample(np.array([0.0, 1e-9]))
            np.testing.assert_allclose(pos[0], [0.012, 0.0], atol=1e-15)
            np.testing.assert_allclose(vel[0], [0.4, 0.0], atol=1e-15)
            np.testing.assert_allclose(pos[1], [0.012 + 0.4e-9, 0.0], atol=1e-15)
            # The cursor at the end agrees with the samples there.
            p_end, v_end, _ = plan.sample(np.array([0.005]))
            assert p_end[0, 0] == pytest.approx(end.s_m, abs=1e-15)
            assert v_end[0, 0] == pytest.approx(end.v_mps, abs=1e-12)


@pytest.mark.parametrize('brake_time_s', [0.0, 0.25])
def test_stopping_tail_stops_on_the_segment(brake_time_s):
    v_ref, a_ref = np.array([2.05, 2.05]), np.array([88.9, 88.9])
    route = Route.build(np.array([[0.0, 0.0], [0.03, 0.0]]), np.zeros(2), v_ref, a_ref)
    for s0, v0 in ((0.005, 0.2), (0.029, 0.3), (0.02, 0.0)):
        tail = stopping_plan(RefCursor(1, s0, v0, False, 0.0), route, brake_time_s)
        t = np.arange(0, 400) * TF
        pos, vel, acc = tail.sample(t)
        assert np.all(np.diff(pos[:, 0]) >= -1e-15)
        assert pos[-1, 0] <= 0.03
        assert not vel[-1].any()
        assert np.all(np.abs(acc[:, 0]) <= 88.9)
        np.testing.assert_array_equal(pos[-1], tail.hold_position())
        if v0 > 0 and brake_time_s == 0.0:
            assert tail.hold_start_s() == pytest.approx(v0 / 88.9)
        if v0 > 0 and brake_time_s > 0.0:
            need = v0 * v0 / (2 * (0.03 - s0))
            assert tail.hold_start_s() == pytest.approx(v0 / min(88.9, max(v0 / 0.25, need)))


def test_a_hold_returns_the_same_bits_at_every_sample():
    route = Route.build(np.array([[0.01, 0.02], [0.0413, 0.02]]), np.zeros(2), [2.0, 2.0],
                        [80.0, 80.0])
    tail = stopping_plan(RefCursor(1, 0.0123456789, 0.37, False, 0.0), route)
    t = np.arange(1, 60) * TF
    first = tail.sample_block(t)
    again = tail.sample_block(t[30:])
    np.testing.assert_array_equal(first[30:], again)
    held = t >= tail.hold_start_s()
    np.testing.assert_array_equal(first[held, 0:2],
                                  np.broadcast_to(tail.hold_position(), (held.sum(), 2)))


def test_zero_scale_is_refused():
    route = Route.build(np.array([[0.0, 0.0], [0.01, 0.0]]), np.zeros(2), [2.0, 2.0],
                        [80.0, 80.0])
    with pytest.raises(ValueError):
        plan_reference(RefCursor(0), route, 0.0, 0.025)
    assert math.isinf(route.v_path_mps[0])


# ------------------------------------------------------------------- tick-aligned arrivals

def on_tick(t_s, tick_s=TF):
    """Return True if t_s is a whole number of ticks (to rounding of a few ulps)."""
    return abs(t_s / tick_s - round(t_s / tick_s)) <= 1e-9


@settings(derandomize=True, max_examples=examples(300, 50), deadline=None)
@given(s0=st.floats(-0.05, 0.05), v0=st.floats(-0.5, 0.5), goal=st.floats(-0.05, 0.05),
       v_lim=st.floats(0.02, 2.5), a_acc=st.floats(1.0, 100.0), a_ratio=st.floats(1.0, 3.0),
       t_start_ticks=st.integers(0, 30), t_frac=st.sampled_from([0.0, 0.37]))
def test_aligned_move_keeps_the_limits_and_arrives_on_a_tick(s0, v0, goal, v_lim, a_acc,
                                                             a_ratio, t_start_ticks, t_frac):
    a_dec = a_acc * a_ratio
    phases = move_phases(s0, v0, goal, v_lim, a_acc, a_dec, a_dec)
    t_start = (t_start_ticks + t_frac) * TF
    out = _tick_aligned_phases(s0, v0, goal, v_lim, a_acc, a_dec, t_start, TF, phases)
    if not phases:
        assert out == phases
        return
    s_end, v_end = integrate(s0, v0, out)[-1]
    assert s_end == pytest.approx(goal, abs=1e-12)
    assert abs(v_end) <= 1e-9
    assert all(d > 0.0 for d, _ in out)
    assert all(abs(a) <= a_dec * (1 + 1e-9) for _, a in out)
    # Never faster than the time-optimal move; the speed stays within its limit or v0.
    assert sum(d for d, _ in out) >= sum(d for d, _ in phases) - 1e-12
    v, peak = v0, abs(v0)
    for d, a in out:
        v += a * d
        peak = max(peak, abs(v))
    assert peak <= max(v_lim, abs(v0)) * (1 + 1e-9)
    if out is not phases:
        # The last two switches (start of the final deceleration, arrival) are ticks.
        t_arrive = t_start + sum(d for d, _ in out)
        assert on_tick(t_arrive) and on_tick(t_arrive - out[-1][0])
        assert np.sign(out[-1][1]) == -np.sign(goal - s0)
        if abs(out[0][1]) > a_acc * (1 + 1e-9):       # faster than a_acc only to slow down
            assert np.sign(out[0][1]) == -np.sign(v0)


@pytest.mark.parametrize('d', [1e-4, 0.003, 0.01, 0.03, 0.047, 0.2])
def test_moves_from_rest_are_aligned_within_a_few_ticks(d):
    v, a = 0.218, 80.0
    phases = move_phases(0.0, 0.0, d, v, a, a)
    out = _tick_aligned_phases(0.0, 0.0, d, v, a, a, 0.0, TF, phases)
    assert out is not phases, 'a move from rest found no tick-aligned profile'
    t_opt, t_al = sum(p[0] for p in phases), sum(p[0] for p in out)
    assert on_tick(t_al) and t_al - t_opt < 4 * TF


def test_plan_with_ticks_arrives_on_ticks_and_holds_whole_ticks():
    plant = PlantConfig.from_params({})
    v_ref, a_ref = ref_limits(plant)
    targets = np.array([[0.0, 0.0], [0.03, 0.0], [0.03, 0.01], [0.0, 0.01], [-0.02, 0.03]])
    route = Route.build(targets, np.array([0.0, 0.0, 0.0123, 0.0, 0.0]),
                        np.minimum(v_ref, 0.218), a_ref)
    start = RefCursor(0, 0.0, 0.0, True, 0.0)
    plan, _, arrivals = plan_reference(start, route, 1.0, math.inf, True, TF)
    free, _, arr_free = plan_reference(start, route, 1.0, math.inf, True)
    assert [j for _, j in arrivals] == [1, 2, 3, 4]
    assert all(on_tick(t) for t, _ in arrivals)
    assert not all(on_tick(t) for t, _ in arr_free)   # the unaligned plan arrives anywhere
    # The dwell of target 2 (12.3 ms) is held for 13 whole ticks: the next move leaves on a tick.
    rows = plan.table
    dwell = [r for r in rows if int(r[1]) == 1 and int(r[2]) == 2]
    assert len(dwell) == 1 and dwell[0][6] == pytest.approx(0.013, abs=1e-12)
    t = np.arange(0, int(round(arrivals[-1][0] / TF)) + 50) * TF
    pos, vel, acc = plan.sample(t)
    for (ta, j) in arrivals:
        i = int(round(ta / TF))
        np.testing.assert_allclose(pos[i], targets[j], atol=1e-12)
    assert np.all(np.abs(vel) <= np.minimum(v_ref, 0.218) * (1 + 1e-9))
    assert np.all(np.abs(acc) <= a_ref * (1 + 1e-9))
