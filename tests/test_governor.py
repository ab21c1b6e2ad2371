"""Tests of the receding-horizon governor: every published step re-checked independently."""

import math

from hypothesis import assume, given, HealthCheck, settings, strategies as st

import numpy as np
import pytest

from budget import examples
from dualstage_common.horizon import EventKind, GovernorStatus
from dualstage_common.params import ParamError
from dualstage_common.pattern import Pattern, PatternError
from dualstage_common.plant_config import PlantConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.feasibility import AxisFeasibilityModel, vertex_input_intervals
from dualstage_governor.governor import Governor, pattern_reach_m

# Agreement allowed between the governor's arithmetic and the independent re-computation
# below (different summation orders of the same sums), not a relaxation of any limit.
ROUNDING_M = 1e-12
ROUNDING_NM = 1e-9


def grid(cols, rows, dx=0.03, dy=0.01):
    """Return a serpentine grid of cols x rows targets (cells dx by dy)."""
    pts = []
    for r in range(rows):
        cs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        pts += [(c * dx, r * dy) for c in cs]
    return Pattern.from_points(pts)


class Steps(list):
    """The CoarseSteps of a run, with the box sizes the constructor committed (steps 0..N)."""

    initial_dv = None


def run(plant, cfg, pattern, max_steps=3000):
    """Step until FINISHED (plus enough steps to verify the last horizon) or STALLED."""
    gov = Governor(plant, cfg, pattern)
    extra = plant.timing.horizon_n + math.ceil(cfg.n_fir / plant.timing.nf) + 2
    steps, end = Steps(), None
    # delta_vel of boxes 0..N (committed before step 0; later ones come with each horizon)
    steps.initial_dv = gov._boxes.view(0, plant.timing.horizon_n + 1)[:, 12:14].copy()
    while len(steps) < max_steps:
        s = gov.step()
        steps.append(s)
        if end is None and s.status in (GovernorStatus.FINISHED, GovernorStatus.STALLED):
            end = s.k + extra
        if end is not None and s.k >= end:
            break
    return gov, steps


def cosine_taps(n_fir):
    """Return the 2 N_fir + 1 taps of eq. 10 from their definition (cosine window, sum 1)."""
    taps = np.cos(np.arange(-n_fir, n_fir + 1) * np.pi / (2 * n_fir))
    return taps / taps.sum()


def recheck(plant, cfg, pattern, steps):
    """
    Re-derive ys_bar, x_bar and the bounds from the published ref and check both conditions.

    Independent of the governor's code path: the FIR, the bounds and eq. 19 are recomputed
    here from their definitions; Prop. 1 uses the per-vertex intervals (the governor uses
    the reduced one-sided rows, with the box sizes it published).
    """
    nf, n = plant.timing.nf, plant.timing.horizon_n
    ts, tf, n_fir = plant.timing.ts_s, plant.timing.tf_s, cfg.n_fir
    ref = np.concatenate([s.ref_pos_m for s in steps])
    vel = np.concatenate([s.ref_vel_mps for s in steps])
    acc = np.concatenate([s.ref_acc_mps2 for s in steps])
    k_last = steps[-1].k
    assert [s.k for s in steps] == list(range(k_last + 1))
    p0 = pattern.targets_m[0]
    pad = np.concatenate([np.broadcast_to(p0, (n_fir + nf, 2)), ref])    # ticks -n_fir-nf..
    vpad = np.concatenate([np.zeros((n_fir + nf, 2)), vel])
    taps = cosine_taps(n_fir)

    def fir(x, centre_tick):
        j = centre_tick + n_fir + nf
        return taps @ x[j - n_fir:j + n_fir + 1]

    m_ver = (ref.shape[0] - 1 - n_fir) // nf                 # last step we can re-filter
    assert m_ver > 0
    ys = np.array([fir(pad, m * nf) for m in range(m_ver + 1)])
    vb = np.array([fir(vpad, m * nf) for m in range(m_ver + 1)])
    np.testing.assert_allclose(ys[0], p0, atol=ROUNDING_M)
    np.testing.assert_array_equal(vb[0], 0.0)
    bmax = np.array([pad[(m - 1) * nf + n_fir + nf:m * nf + n_fir + nf + 1].max(axis=0)
                     for m in range(1, m_ver + 1)])
    bmin = np.array([pad[(m - 1) * nf + n_fir + nf:m * nf + n_fir + nf + 1].min(axis=0)
                     for m in range(1, m_ver + 1)])
    # chord form (issue 13.1): ref at the instants m Ts, w(m) = max |ref - chord| of period m
    r_at = np.array([pad[m * nf + n_fir + nf] for m in range(m_ver + 1)])
    frac = np.arange(nf + 1)[:, None] / nf
    w = np.array([np.abs(pad[(m - 1) * nf + n_fir + nf:m * nf + n_fir + nf + 1]
                         - (r_at[m - 1] + (r_at[m] - r_at[m - 1]) * frac)).max(axis=0)
                  for m in range(1, m_ver + 1)])
    # box sizes: box(k+N) is published with step k; boxes 0..N-1 were committed before
    # step 0 (run() keeps them; other callers: the configured delta_vel)
    dv = np.full((m_ver + 1, 2), cfg.delta_vel_mps)
    first = getattr(steps, 'initial_dv', None)
    if first is not None:
        dv[:min(len(first), m_ver + 1)] = first[:m_ver + 1]
    for s in steps:
        if s.k + n <= m_ver:
            dv[s.k + n] = [s.horizon[ax].delta_vel_mps for ax in range(2)]
    assert np.all(dv >= cfg.delta_vel_mps - 1e-15)
    assert np.all(dv <= cfg.delta_vel_top_mps + 1e-15)
    # The published horizons agree with each other and with the re-computation.
    for s in steps:
        k = s.k
        for ax in range(2):
            h = s.horizon[ax]
            assert h.ys_bar_m.shape == (n,) and h.ref_max_m.shape == (n + 1,)
            for idx in range(n + 1):
                m = k + 1 + idx
                if m > m_ver:
                    break
                if idx < n:
                    assert abs(h.ys_bar_m[idx] - ys[m, ax]) <= ROUNDING_M
                assert abs(h.ref_max_m[idx] - bmax[m - 1, ax]) <= ROUNDING_M
                assert abs(h.ref_min_m[idx] - bmin[m - 1, ax]) <= ROUNDING_M
                assert abs(h.chord_dev_m[idx] - w[m - 1, ax]) <= ROUNDING_M
                if idx < n:
                    assert h.ref_pos_m[idx] == r_at[m, ax]
            if k + n <= m_ver:
                assert abs(h.terminal[0] - ys[k + n, ax]) <= ROUNDING_M
                assert abs(h.terminal[1] - vb[k + n, ax]) <= ROUNDING_M
        if k + 1 <= m_ver:
            np.testing.assert_allclose(s.ref_max_m, bmax[k], atol=ROUNDING_M)
            np.testing.assert_allclose(s.ref_min_m, bmin[k], atol=ROUNDING_M)
    # Both conditions for every step m = 1..m_ver (the MPC's steps 1..N included).
    for ax, name in enumerate(('x', 'y')):
        model = AxisFeasibilityModel.from_plant(plant, name, cfg.delta_pos_m, cfg.delta_vel_mps)
        c, f = plant.coarse[ax], plant.fine[ax]
        d = (f.stroke_m - c.accel_bound_mps2 * ts ** 2 / 8
             - f.a_max_mps2 * tf ** 2 / 8)                           # tightened stroke
        for m in range(1, m_ver + 1):
            lo, hi = vertex_input_intervals(model, np.array([ys[m - 1, ax], vb[m - 1, ax]]),
                                            np.array([ys[m, ax], vb[m, ax]]),
                                            dv[m - 1, ax], dv[m, ax])
            assert np.all(lo <= hi + ROUNDING_NM), f'Prop. 1 fails at step {m}, axis {name}'
        assert np.all(np.abs(ys[1:, ax]) + cfg.delta_pos_m <= c.stroke_m + ROUNDING_M)
        assert np.all(np.abs(vb[1:, ax]) + dv[1:, ax] <= c.v_max_mps + ROUNDING_M)
        for y, r in ((ys[:-1, ax], r_at[:-1, ax]), (ys[1:, ax], r_at[1:, ax])):
            assert np.all(np.abs(r - y) + cfg.delta_pos_m + w[:, ax] <= d + ROUNDING_M), \
                f'eq. 19 (chord form) fails on axis {name}'
    # ref stays within the ref limits, so ref - y_s within the fine limits; no jumps.
    v_ref = np.array([plant.ref_v_max_mps(a) for a in ('x', 'y')])
    a_ref = np.array([plant.ref_a_max_mps2(a) for a in ('x', 'y')])
    assert np.all(np.abs(vel) <= v_ref * (1 + 1e-12))
    assert np.all(np.abs(acc) <= a_ref * (1 + 1e-12))
    assert np.all(np.abs(np.diff(vpad, axis=0)) <= a_ref * tf * (1 + 1e-9) + 1e-15)
    chord = np.diff(pad, axis=0) - tf * 0.5 * (vpad[1:] + vpad[:-1])
    assert np.all(np.abs(chord) <= a_ref * tf ** 2 / 4 + 1e-11)
    return ys, vb


def reached_targets(plant, pattern, steps):
    """Return the target indices of the TARGET_REACHED events, checking each against ref."""
    nf, tf = plant.timing.nf, plant.timing.tf_s
    a_ref = max(plant.ref_a_max_mps2(a) for a in ('x', 'y'))
    ref = np.concatenate([s.ref_pos_m for s in steps])
    vel = np.concatenate([s.ref_vel_mps for s in steps])
    out = []
    for s in steps:
        for e in s.events:
            assert e.step == s.k and e.cause
            if e.kind != EventKind.TARGET_REACHED:
                continue
            j = e.target_index
            out.append(j)
            window = slice(max(0, s.k * nf - 1), (s.k + 1) * nf + 1)
            # ref passes through the target at rest at some instant of this period: the
            # nearest tick is within a_ref Tf^2 of it and slower than a_ref Tf.
            gap = np.max(np.abs(ref[window] - pattern.targets_m[j]), axis=1)
            i = int(np.argmin(gap))
            assert gap[i] <= a_ref * tf ** 2, f'target {j} not on ref at step {s.k}'
            assert np.max(np.abs(vel[window][i])) <= a_ref * tf * (1 + 1e-9)
            held = int(pattern.dwell_s[j] / tf) - 1             # whole ticks inside the dwell
            if held > 0:
                first = window.start + i + (gap[i] != 0.0)
                np.testing.assert_array_equal(
                    ref[first:first + held], np.broadcast_to(pattern.targets_m[j], (held, 2)))
    return out


PLANT = PlantConfig.from_params({})


def test_grid_is_finished_feasibly_and_in_order():
    pattern = grid(3, 2)
    cfg = GovernorConfig()
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == list(range(len(pattern)))
    kinds = [e.kind for s in steps for e in s.events]
    assert kinds.count(EventKind.FINISHED) == 1
    finish = next(s for s in steps if s.finished)
    h = finish.horizon
    np.testing.assert_allclose(h.x.ys_bar_m, pattern.targets_m[-1, 0], atol=ROUNDING_M)
    np.testing.assert_allclose(h.y.ys_bar_m, pattern.targets_m[-1, 1], atol=ROUNDING_M)
    assert h.x.terminal[1] == 0.0 and h.y.terminal[1] == 0.0
    assert all(s.finished for s in steps[steps.index(finish):])
    # With the old cruise cap (factor 1; off by default since issue 13) and the per-step
    # box sizing (issue 13.2) nothing binds here: no slowdown, and some boxes grew. The
    # fixed box of the paper binds (Prop. 1) and its slowdowns are reported; the previous
    # bisect settings (no cap, no alignment, growth 1.4, tolerance 0.1, fixed box) slow down
    # later too, so that SLOWED statuses are checked (one plan: the whole-pattern planning of
    # issue 13.3 would run the capped plan here).
    capped = GovernorConfig(cruise_cap_factor=1.0)
    gov_c, steps_c = run(PLANT, capped, pattern)
    assert gov_c.finished
    recheck(PLANT, capped, pattern, steps_c)
    assert not any(e.kind == EventKind.SLOWDOWN for s in steps_c for e in s.events)
    sizes = [s.horizon[ax].delta_vel_mps for s in steps_c for ax in range(2)]
    assert max(np.max(steps_c.initial_dv), max(sizes)) > cfg.delta_vel_mps   # a box grew
    assert steps_c[-1].horizon.x.delta_vel_mps == cfg.delta_vel_mps         # and shrank back
    fixed = GovernorConfig(cruise_cap_factor=1.0, delta_vel_max_factor=1.0)
    gov_f, steps_f = run(PLANT, fixed, pattern)
    assert gov_f.finished
    recheck(PLANT, fixed, pattern, steps_f)
    assert any(e.kind == EventKind.SLOWDOWN for s in steps_f for e in s.events)
    assert all(s.horizon.x.delta_vel_mps == fixed.delta_vel_mps for s in steps_f)
    before = GovernorConfig(speed_search='bisect', cruise_cap_factor=0.0, align_arrivals=False,
                            scale_growth=1.4, scale_rel_tol=0.1, delta_vel_max_factor=1.0,
                            plan_cruise_cap_factor=0.0)
    gov_b, steps_b = run(PLANT, before, pattern)
    assert gov_b.finished
    recheck(PLANT, before, pattern, steps_b)
    assert GovernorStatus.SLOWED in [s.status for s in steps_b]
    for s in steps[1:] + steps_b[1:]:
        fallbacks = [e for e in s.events if e.kind == EventKind.FALLBACK]
        assert bool(fallbacks) == (s.status == GovernorStatus.FALLBACK)
        slowdowns = [e for e in s.events if e.kind == EventKind.SLOWDOWN]
        assert bool(slowdowns) <= (s.status == GovernorStatus.SLOWED or s.status.value >= 3)


def test_ours_caps_the_cruise_at_eq_19_and_arrives_on_ticks():
    # With the cruise cap (factor 1): ref never faster than (d - delta_pos) / Ts per axis, the
    # steady cruise of the per-period rows, and every target is reached at a tick. Paper
    # mode ignores both.
    pattern = Pattern.from_points([(0.0, 0.0), (0.06, 0.0), (0.06, 0.012), (0.0, 0.03)],
                                  [0.0, 0.0, 0.0123, 0.0])
    cfg = GovernorConfig(cruise_cap_factor=1.0)
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == [0, 1, 2, 3]
    tf, ts = PLANT.timing.tf_s, PLANT.timing.ts_s
    cap = np.array([PLANT.stroke_bound_m(n) - cfg.delta_pos_m for n in ('x', 'y')]) / ts
    np.testing.assert_allclose(gov.cruise_cap_mps(), cap, rtol=1e-12)
    vel = np.concatenate([s.ref_vel_mps for s in steps])
    assert np.all(np.abs(vel) <= cap * (1 + 1e-9))
    assert np.abs(vel[:, 0]).max() > 0.9 * cap[0]          # the cap is what limits the speed
    times = [float(e.cause.split('t = ')[1].split()[0]) for s in steps for e in s.events
             if e.kind == EventKind.TARGET_REACHED and e.target_index > 0]
    assert len(times) == 3
    for t in times:
        assert abs(t / tf - round(t / tf)) <= 1e-6, t     # printed to 1 us
    paper = GovernorConfig(speed_search='paper')
    gov_p, steps_p = run(PLANT, paper, pattern)
    assert gov_p.finished
    vel_p = np.concatenate([s.ref_vel_mps for s in steps_p])
    assert np.abs(vel_p[:, 0]).max() > cap[0]


def test_paper_mode_terminates_and_stays_feasible():
    pattern = Pattern.from_points([(0.0, 0.0), (0.02, 0.0), (0.02, 0.01)], [0.0, 0.01, 0.0])
    cfg = GovernorConfig(speed_search='paper', max_slowdown_iters=40)
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == [0, 1, 2]
    scales = {s.speed_scale for s in steps if s.status == GovernorStatus.SLOWED}
    # Algorithm 1: every slowed scale is a power of sigma.
    for sc in scales:
        i = round(math.log(sc) / math.log(0.9))
        assert sc == pytest.approx(0.9 ** i, rel=1e-12)


def test_hard_stopping_tail_alone_is_feasible_too():
    # Only the full-deceleration tail of docs/internals.md: slower, still feasible.
    pattern = Pattern.from_points([(0.0, 0.0), (0.015, 0.005)], [0.0, 0.02])
    cfg = GovernorConfig(soft_stop_factor=0.0)
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == [0, 1]


def test_stalled_when_no_slowdown_can_resume():
    # Only scales 1 and 0.9 are tried: from rest both jump too far for the fine stroke.
    pattern = Pattern.from_points([(0.0, 0.0), (0.05, 0.0)])
    cfg = GovernorConfig(speed_search='paper', max_slowdown_iters=1, stall_steps=5)
    gov, steps = run(PLANT, cfg, pattern, max_steps=200)
    assert gov.stalled and not gov.finished
    stalled = [e for s in steps for e in s.events if e.kind == EventKind.STALLED]
    assert len(stalled) == 1
    first = next(s.k for s in steps if s.status == GovernorStatus.STALLED)
    assert all(s.status == GovernorStatus.STALLED for s in steps[first:])
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == [0]


def test_runs_are_deterministic():
    pattern = grid(2, 2)
    a = run(PLANT, GovernorConfig(), pattern, max_steps=120)[1]
    b = run(PLANT, GovernorConfig(), pattern, max_steps=120)[1]
    for sa, sb in zip(a, b):
        np.testing.assert_array_equal(sa.ref_pos_m, sb.ref_pos_m)
        np.testing.assert_array_equal(sa.horizon.x.ys_bar_m, sb.horizon.x.ys_bar_m)
        assert sa.status == sb.status


def test_start_is_at_rest_on_the_first_target():
    pattern = Pattern.from_points([(0.01, -0.02), (0.03, -0.02)], [0.1, 0.0])
    cfg = GovernorConfig()
    gov = Governor(PLANT, cfg, pattern)
    s = gov.step()
    assert s.k == 0
    np.testing.assert_array_equal(s.ref_pos_m,
                                  np.broadcast_to([0.01, -0.02], (PLANT.timing.nf, 2)))
    assert not s.ref_vel_mps.any()
    reached = [e for e in s.events if e.kind == EventKind.TARGET_REACHED]
    assert [e.target_index for e in reached] == [0]
    # ref leads ys_bar by the FIR half window, so it rests N_fir Tf on the first target.
    assert gov.start_hold_s == pytest.approx(cfg.n_fir * PLANT.timing.tf_s)


def test_bad_setups_are_refused():
    pattern = Pattern.from_points([(0.0, 0.0), (0.01, 0.0)])
    with pytest.raises(ParamError, match='n_fir'):
        Governor(PLANT, GovernorConfig(n_fir=10), pattern)
    with pytest.raises(ParamError, match='delta_pos'):
        Governor(PLANT, GovernorConfig(delta_pos_m=0.0095), pattern)
    with pytest.raises(ParamError, match='delta_vel'):
        Governor(PLANT, GovernorConfig(delta_vel_mps=0.2), pattern)
    reach = pattern_reach_m(PLANT, GovernorConfig())
    assert reach == pytest.approx((0.247, 0.247))
    with pytest.raises(PatternError, match='target 1'):
        Governor(PLANT, GovernorConfig(), Pattern.from_points([(0.0, 0.0), (0.0, 0.2471)]))
    Governor(PLANT, GovernorConfig(), Pattern.from_points([(0.0, 0.0), (0.0, 0.247)]))


def test_config_is_validated_and_read_from_params():
    cfg = GovernorConfig.from_params({'governor.n_fir': 300, 'governor.speed_search': 'paper',
                                      'mpc.horizon': 3})
    assert cfg.n_fir == 300 and cfg.speed_search == 'paper'
    assert cfg.min_speed_scale == pytest.approx(0.9 ** 60)
    assert 'governor.delta_pos_m' in GovernorConfig.keys()
    for bad in ({'slowdown_factor': 1.0}, {'speed_search': 'fast'}, {'n_fir': 0},
                {'delta_pos_m': -0.001}, {'scale_growth': 0.5}, {'max_slowdown_iters': 2.5}):
        with pytest.raises(ParamError):
            GovernorConfig(**bad)
    with pytest.raises(ParamError, match='governor.'):
        GovernorConfig.from_params({'governor.slowdown_factor': 1.5})


# A generated machine must leave rest at a speed scale this many times the slowest one the
# governor tries (the check below is a proxy for the governor's own first move, which it
# matches to within about 20 %).
LEAVE_REST_MARGIN = 2.0


def leaves_rest(plant, n_fir, delta_pos_m, delta_vel_mps, scale):
    """
    Return True if ys_bar of the shortest move at speed scale `scale` passes Prop. 1.

    The shortest move from rest: ref accelerates at scale a_ref for one coarse period and
    brakes at scale a_ref for one (on one axis). Prop. 1 leaves ys_bar a slack of about
    delta_vel (b/J) Ts^2 / 6 off the coarse dynamics per step, while the N_fir window turns the
    steps of ref's acceleration into a jerk of ys_bar of about scale a_ref / (N_fir Tf): with
    little damping, a heavy table, a small delta_vel and a short window the slack is too thin
    for even the slowest scale, and the governor (rightly) stalls at rest. Independent of the
    governor's code: the FIR from its definition, Prop. 1 by the per-vertex intervals.
    """
    nf, ts, tf = plant.timing.nf, plant.timing.ts_s, plant.timing.tf_s
    taps = cosine_taps(n_fir)
    n_steps = (2 * n_fir) // nf + 4
    # Ticks -N_fir .. n_steps Nf + N_fir; ref leaves rest after tick N_fir, so that ys_bar(0)
    # is at rest and ys_bar(1) sees the first moving samples at the edge of its window.
    t = np.clip((np.arange(-n_fir, n_steps * nf + n_fir + 1) - n_fir) * tf, 0.0, 2.0 * ts)
    up = np.minimum(t, ts)
    down = t - up
    for name in ('x', 'y'):
        a = scale * plant.ref_a_max_mps2(name)
        pos = 0.5 * a * up ** 2 + a * ts * down - 0.5 * a * down ** 2
        vel = a * (up - down)
        x = np.array([[taps @ pos[m * nf:m * nf + 2 * n_fir + 1],
                       taps @ vel[m * nf:m * nf + 2 * n_fir + 1]] for m in range(n_steps + 1)])
        model = AxisFeasibilityModel.from_plant(plant, name, delta_pos_m, delta_vel_mps)
        for m in range(1, n_steps + 1):
            lo, hi = vertex_input_intervals(model, x[m - 1], x[m])
            if not np.all(lo <= hi):
                return False
    return True


def test_leaves_rest_tells_the_default_machine_from_a_stalling_one():
    cfg = GovernorConfig()
    assert leaves_rest(PLANT, cfg.n_fir, cfg.delta_pos_m, cfg.delta_vel_mps,
                       LEAVE_REST_MARGIN * cfg.min_speed_scale)
    # Little damping, a heavy table and a thin box: Prop. 1 has no room for a 0.1 s window.
    slack = PlantConfig.from_params({'coarse.x.damping_nspm': 20.0,
                                     'coarse.x.inertia_kg': 45.0})
    assert not leaves_rest(slack, 100, 0.002, 0.02, 0.9 ** 45)
    assert leaves_rest(slack, 250, 0.002, 0.02, LEAVE_REST_MARGIN * 0.9 ** 45)


@st.composite
def scenarios(draw):
    nf = draw(st.sampled_from([10, 25]))
    flat = {
        'timing.nf': nf, 'timing.horizon_n': draw(st.sampled_from([3, 12, 40])),
        'fine.x.stroke_m': draw(st.floats(0.006, 0.015)),
        'fine.y.stroke_m': draw(st.floats(0.006, 0.015)),
        'fine.x.v_max_mps': draw(st.floats(2.0, 4.0)),
        'fine.y.a_max_mps2': draw(st.floats(60.0, 150.0)),
    }
    for ax in ('x', 'y'):
        flat[f'coarse.{ax}.inertia_kg'] = draw(st.floats(20.0, 45.0))
        flat[f'coarse.{ax}.damping_nspm'] = draw(st.floats(20.0, 300.0))
    plant = PlantConfig.from_params(flat)
    d = min(plant.stroke_bound_m(n) for n in ('x', 'y'))
    delta_pos_m = draw(st.floats(0.0005, 0.5 * d))
    delta_vel_mps = draw(st.floats(0.02, 0.06))
    max_slowdown_iters = 45
    # Windows of 0.1 s and more, among those with which this machine can leave rest (with
    # little damping only the longer one): a machine that cannot is not a valid machine.
    slowest = GovernorConfig(max_slowdown_iters=max_slowdown_iters).min_speed_scale
    windows = [w for w in (100, 250) if leaves_rest(plant, w, delta_pos_m, delta_vel_mps,
                                                    LEAVE_REST_MARGIN * slowest)]
    assume(windows)
    cfg = GovernorConfig(
        n_fir=draw(st.sampled_from(windows)),
        delta_pos_m=delta_pos_m,
        delta_vel_mps=delta_vel_mps,
        speed_search=draw(st.sampled_from(['lookahead', 'lookahead', 'bisect', 'paper'])),
        soft_stop_factor=draw(st.sampled_from([0.5, 1.0])),
        max_slowdown_iters=max_slowdown_iters)
    n = draw(st.integers(2, 4))
    pts = [(0.0, 0.0)]
    while len(pts) < n:
        p = (draw(st.floats(-0.02, 0.02)), draw(st.floats(-0.02, 0.02)))
        if max(abs(p[0] - pts[-1][0]), abs(p[1] - pts[-1][1])) > 5e-4:
            pts.append(p)
    dwell = [draw(st.sampled_from([0.0, 0.0, 0.004, 0.03])) for _ in pts]
    return plant, cfg, Pattern.from_points(pts, dwell)


# 40 derandomized machines (the same ones on every run; each ~0.8 s), the full governor run
# and rechecked on each. They draw every sampled option at least 7 times (counted: nf 10/25:
# 33/7; N 3/12/40: 10/18/12; n_fir 100/250: 10/30; search paper/lookahead/bisect: 10/15/15;
# soft stop 0.5/1.0: 9/31; 2/3/4 targets: 9/9/22). 100 cost 90 s of make test (issue 17.4);
# the guarantee at scale is bench/sweep.py's 200 closed-loop cases (make bench).
@settings(derandomize=True, max_examples=examples(40, 8), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example])
@given(scenario=scenarios())
def test_random_scenarios_are_feasible_and_finish(scenario):
    plant, cfg, pattern = scenario
    try:
        gov, steps = run(plant, cfg, pattern, max_steps=2500)
    except ParamError:
        assume(False)                 # e.g. a box at rest that u_max cannot keep: refused
    assert gov.finished, f'not finished after {len(steps)} steps'
    recheck(plant, cfg, pattern, steps)
    assert reached_targets(plant, pattern, steps) == list(range(len(pattern)))


@pytest.mark.parametrize('points', [
    [(0.0, 0.0), ('+x', 0.0)], [('+x', 0.0), (0.0, 0.0)], [(0.0, 0.0), (0.0, '-y')],
    [('-x', '+y'), (0.0, 0.0)]], ids=['to-edge', 'from-edge', 'to-y-edge', 'corner'])
def test_targets_on_the_reach_boundary_finish(points):
    # the reach d_max,s - delta_pos included: ys_bar at rest there is the FIR of a constant,
    # a few ulps off, and must not fail its own box-in-stroke check (issue 16.5)
    cfg = GovernorConfig()
    reach = pattern_reach_m(PLANT, cfg)
    sign = {'+x': reach[0], '-x': -reach[0], '+y': reach[1], '-y': -reach[1]}
    pattern = Pattern.from_points([[sign.get(c, c) for c in p] for p in points])
    gov, steps = run(PLANT, cfg, pattern)
    assert gov.finished and not gov.stalled
    recheck(PLANT, cfg, pattern, steps)
    assert reached_targets(PLANT, pattern, steps) == list(range(len(pattern)))


def _cursor_steps(gov, cursors):
    """Feed cursors to the liveness rule one committed step each; return the STALLED step."""
    for n, c in enumerate(cursors):
        gov._cursor = c
        if gov._no_progress(n, c.target, []):
            return n
    return None


def test_a_creeping_or_cycling_reference_ends_in_stalled_in_bounded_steps():
    # issue 16.6: a commit -> fallback -> rest cycle creeps by far less than a micrometre per
    # step; it is no progress, so STALLED comes after stall_steps steps, not at the run's end
    from dualstage_governor.governor import PROGRESS_MIN_M
    from dualstage_governor.profile import RefCursor
    cfg = GovernorConfig(stall_steps=20)
    gov = Governor(PLANT, cfg, Pattern.from_points([(0.0, 0.0), (0.01, 0.0)]))
    creep = [RefCursor(1, 1e-3 + n * 1e-3 * PROGRESS_MIN_M, 0.0 if n % 3 else 1e-4, False)
             for n in range(100)]
    stalled_at = _cursor_steps(gov, creep)
    assert stalled_at is not None and stalled_at <= cfg.stall_steps + 1
    assert gov.stalled


def test_steady_progress_or_a_new_target_never_stalls():
    from dualstage_governor.governor import PROGRESS_MIN_M
    from dualstage_governor.profile import RefCursor
    cfg = GovernorConfig(stall_steps=20)
    pattern = Pattern.from_points([(0.0, 0.0), (0.01, 0.0), (0.02, 0.0)])
    gov = Governor(PLANT, cfg, pattern)
    slow = [RefCursor(1, n * 1.5 * PROGRESS_MIN_M, 1e-4, False) for n in range(100)]
    assert _cursor_steps(gov, slow) is None
    # resting 15 steps, then the next target: the count starts again
    rest = [RefCursor(1, 5e-3, 0.0, False)] * 15 + [RefCursor(2, 0.0, 0.0, True)] * 15
    assert _cursor_steps(gov, rest) is None


def test_hold_cap_bounds_ref_speed_by_what_the_command_hold_leaves():
    # 2 (1 - share) a_max,f / (w_f^2 Tf): 0.279 m/s with the defaults (above the cruise cap,
    # so the default runs do not see it); a fine stage with a_max,f = 50 m/s^2 is capped at
    # half of that, and ref never moves faster on any axis
    cfg = GovernorConfig()
    pattern = Pattern.from_points([(0.0, 0.0), (0.06, 0.03)])
    gov = Governor(PLANT, cfg, pattern)
    w, tf = PLANT.fine[0].omega_radps, PLANT.timing.tf_s
    expected = 2 * (1 - cfg.ref_accel_share) * PLANT.fine[0].a_max_mps2 / (w * w * tf)
    np.testing.assert_allclose(gov.hold_cap_mps(), [expected, expected])
    assert np.all(gov.hold_cap_mps() > gov.cruise_cap_mps())
    slow = PlantConfig.from_params({'fine.x.a_max_mps2': 50.0, 'fine.y.a_max_mps2': 50.0})
    gov_s, steps = run(slow, cfg, pattern)
    cap = gov_s.hold_cap_mps()
    assert np.all(cap < gov_s.cruise_cap_mps())
    vel = np.concatenate([s.ref_vel_mps for s in steps])
    assert np.all(np.abs(vel) <= cap * (1 + 1e-12))
    assert np.max(np.abs(vel[:, 0])) > 0.9 * cap[0]          # and the cap is what binds
    assert gov_s.finished
