"""
Receding-horizon reference governor (Problem 1): ref, ys_bar and the MPC horizon each Ts.

At coarse step k the governor commits step M = k + N + 1: the Nf new ref samples that
ys_bar(M) needs (ticks (M-1) Nf + N_fir + 1 .. M Nf + N_fir), ys_bar(M) and x_bar_s(M) by
eq. 10 and the ref bounds of period M (eq. 18). So at step k the MPC gets ys_bar(k+1..k+N),
x_bar_s(k+N) and ref_max/min(k+1..k+N+1), all fixed for good.

A candidate for the new samples is committed only if step M passes Prop. 1, the box limits
(5a) and eq. 19, and so does a stopping tail from the candidate's last ref state: brake to
rest, hold, and check every step until two equal boxes at rest (after which every step
repeats a check already passed). Two tails are tried: first a soft one (brake over
soft_stop_factor N_fir Tf, or just hard enough to stop on the target), then the hard one of
docs/internals.md (brake at the full ref deceleration). Accepting either keeps the
invariant, and since the hard tail is always tried, every candidate docs/internals.md
accepts is accepted here too; the soft tail, when it passes, is the gentler fallback.

Candidates are profiles at a speed scale s (ref limits s v_ref, s a_ref), re-planned from the
committed ref state, so continuous in position and velocity: 'paper' runs Algorithm 1
(s = sigma^i from 1), 'bisect' the largest feasible s not above growth x the last committed
one. In 'bisect' v_ref is first capped at the steady cruise eq. 19 admits (cruise_cap_mps)
and each move decelerates and arrives on fine ticks (GovernorConfig.align_arrivals): both
only shape the candidates (tighter ref limits, the same checks). 'lookahead' (speed_plan)
commits the largest s whose plan continued for lookahead_steps, then stopped, passes (that
tail becomes the fallback). If no candidate passes
within the evaluation budget, the governor follows the verified stopping tail of the
previous commit: its steps are checked already and its remainder is again a verified
stopping tail, so it never hands out an unchecked step. From rest the search retries every
step (down to the slowest scale). Liveness: after stall_steps committed steps without
progress toward the next target (a new target, dwell held, or PROGRESS_MIN_M along the move)
it reports STALLED, whether it rests, creeps or cycles commit -> fallback -> rest.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Callable, Optional

import numpy as np

from dualstage_common.horizon import AxisHorizon, CoarseHorizon, CoarseStep, EventKind
from dualstage_common.horizon import GovernorEvent, GovernorStatus
from dualstage_common.params import ParamError
from dualstage_common.pattern import Pattern, PatternError
from dualstage_common.plant_config import AXES, PlantConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.feasibility import (AxisFeasibilityModel, ChainChecker,
                                            chord_deviation_m, ROW_WIDTH, Violation)
from dualstage_governor.fir import fir_taps
from dualstage_governor.pattern_plan import candidate_configs, PatternPlan, plan_pattern
from dualstage_governor.profile import (continued_stopping_plan, PiecewiseReference,
                                        plan_reference, ref_limits, RefCursor, Route,
                                        stopping_plan)
from dualstage_governor.speed_plan import lookahead_search, SpeedSearchConfig
from dualstage_governor.visit_order import apply_visit_order

PROGRESS_MIN_M = 1e-6   # [m] path advance that counts as progress toward the next target
BOX_GROWTH = 1.5        # [-] per-step factor by which a terminal box's delta_vel may change

_VIOLATION_TEXT = {
    Violation.REACH: 'reachability (Prop. 1)',
    Violation.STROKE: 'terminal box outside the coarse stroke (5a)',
    Violation.SPEED: 'terminal box outside the coarse speed limit (5a)',
    Violation.REF_START: 'eq. 19 (chord form) at the period start',
    Violation.REF_END: 'eq. 19 (chord form) at the period end',
}


def pattern_reach_m(plant: PlantConfig, cfg: GovernorConfig) -> tuple[float, float]:
    """
    Return the largest |target| per axis [m] the governor accepts (for load_pattern_csv).

    ys_bar comes to rest on every target and its terminal box must lie inside the coarse
    stroke (5a), so the reach is d_max,s - delta_pos (not the coarse stroke plus the fine
    field: the paper's ys_bar never parks the coarse stage short of a target).
    """
    return tuple(c.stroke_m - cfg.delta_pos_m for c in plant.coarse)


def _cruise_cap_mps(models: tuple[AxisFeasibilityModel, ...], cfg: GovernorConfig,
                    ts_s: float, factor: float) -> np.ndarray:
    """Return factor (d - delta_pos) / Ts per axis [m/s] (Governor.cruise_cap_mps)."""
    return np.array([factor * (m.stroke_bound_m - cfg.delta_pos_m) / ts_s for m in models])


def _hold_cap_mps(plant: PlantConfig, cfg: GovernorConfig) -> np.ndarray:
    """Return 2 (1 - share) a_max,f / (w_f^2 Tf) per axis [m/s] (Governor.hold_cap_mps)."""
    share = cfg.ref_accel_share
    return np.array([2.0 * (1.0 - share) * f.a_max_mps2 / (f.omega_radps ** 2
                                                          * plant.timing.tf_s)
                     if share < 1.0 else np.inf for f in plant.fine])


def route_limits(plant: PlantConfig, cfg: GovernorConfig,
                 models: tuple[AxisFeasibilityModel, ...]) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the ref limits (v [m/s], a [m/s^2]) per axis that the governor's route is planned at.

    profile.ref_limits, with (not in 'paper') the cruise cap and the hold cap when
    cruise_cap_factor > 0, else (lookahead) the hold cap alone. The cruise cap enters the
    governor only here: two configurations with the same limits plan the same run.
    """
    v_ref, a_ref = ref_limits(plant, cfg.ref_accel_share)
    if cfg.cruise_cap_factor > 0.0 and cfg.speed_search != 'paper':
        # the speed shaping of bisect: eq. 19's steady cruise and the fine stage's hold
        v_ref = np.minimum(v_ref, _cruise_cap_mps(models, cfg, plant.timing.ts_s,
                                                  cfg.cruise_cap_factor))
        v_ref = np.minimum(v_ref, _hold_cap_mps(plant, cfg))
    elif cfg.speed_search == 'lookahead':
        # lookahead needs no cruise cap; the hold cap protects the fine stage's a_max,f
        v_ref = np.minimum(v_ref, _hold_cap_mps(plant, cfg))
    return v_ref, a_ref


def _same_route_limits(plant: PlantConfig, configs: list[GovernorConfig]) -> bool:
    """Return True if every config plans its route at the same limits (route_limits)."""
    cfg = configs[0]
    models = tuple(AxisFeasibilityModel.from_plant(plant, a, cfg.delta_pos_m, cfg.delta_vel_mps)
                   for a in AXES)
    first = route_limits(plant, cfg, models)
    return all(all(np.array_equal(x, y) for x, y in zip(first, route_limits(plant, c, models)))
               for c in configs[1:])


class _Store:
    """Rows indexed by an absolute integer (fine tick or coarse step), appended in order."""

    def __init__(self, first: int, width: int, capacity: int = 8192):
        self.data = np.empty((capacity, width))
        self.first = first          # absolute index of data[0]
        self.end = first            # one past the last stored index

    def append(self, rows: np.ndarray) -> None:
        n = rows.shape[0]
        used = self.end - self.first
        if used + n > self.data.shape[0]:
            grown = np.empty((max(2 * self.data.shape[0], used + n), self.data.shape[1]))
            grown[:used] = self.data[:used]
            self.data = grown
        self.data[used:used + n] = rows
        self.end += n

    def view(self, lo: int, hi: int) -> np.ndarray:
        """Return rows lo .. hi - 1 (a view)."""
        if lo < self.first or hi > self.end:
            raise IndexError(f'rows {lo}..{hi - 1} outside {self.first}..{self.end - 1}')
        return self.data[lo - self.first:hi - self.first]

    def drop_before(self, index: int) -> None:
        """Forget rows before index once enough of them have piled up."""
        dead = index - self.first
        if dead > 4096:
            used = self.end - self.first
            self.data[:used - dead] = self.data[dead:used]
            self.first = index


@dataclass
class _Candidate:
    """A candidate commit of step M with its checked stopping tail."""

    ok: bool
    scale: float
    block: np.ndarray         # (Nf, 6) new ref samples: position, velocity, acceleration
    rows: Optional[np.ndarray]          # (J+1, 12) steps M..M+J: feasibility.ROW_WIDTH
    tail: Optional[PiecewiseReference]  # stopping tail from tick M Nf + N_fir
    end: RefCursor            # cursor at tick M Nf + N_fir
    arrivals: list[tuple[float, int]]
    cause: str = ''
    ahead: bool = False       # passed with the look-ahead tail (speed_plan)


@dataclass
class _Tail:
    """The verified stopping tail of the last commit; rows[0] is step first_step."""

    plan: PiecewiseReference  # time 0 is tick i_fix(first_step)
    first_step: int
    rows: np.ndarray          # (n, 12) verified step rows (feasibility.ROW_WIDTH columns)
    used: int = 0             # steps already committed along it


class Governor:
    """
    Reference governor: call step() once per coarse step k = 0, 1, 2, ...

    Start: everything at rest on the first target (ref, ys_bar, the boxes); ref stays there
    for max(dwell of the first target, N_fir Tf), which makes ys_bar(0) the target itself.
    The constructor commits steps 1..N; their events come with step 0. Before that, with
    cfg.plan_cruise_cap_factor on, it plans the whole pattern (pattern_plan: its own plan and
    the capped one, each as a governor of its own) and then runs the faster: self.cfg is the
    chosen candidate's configuration, self.requested_cfg the one given, self.plan the
    outcome (None without planning). progress receives planning's progress lines (None:
    stderr, only if planning lasts over a second), and its summary (always with
    always_summarize).

    Events (CoarseStep.events): SLOWDOWN when the top scale failed and a slower one was
    committed (cause: the first failed check), FALLBACK when the stopping tail is followed,
    TARGET_REACHED in the period in which ref arrives on a target, FINISHED once (every target
    reached and held, and ys_bar and the boxes of the whole horizon at rest on the last
    target, for settle_steps more steps), STALLED once. The status is that of the commit of
    the step (NOMINAL at scale 1, SLOWED, FALLBACK), FINISHED or STALLED overriding it.
    """

    def __init__(self, plant: PlantConfig, cfg: GovernorConfig, pattern: Pattern,
                 progress: Optional[Callable[[str], None]] = None,
                 always_summarize: bool = False):
        # cfg.visit_order: the targets are planned in this order (a no-op for a pattern the
        # scenario reordered already); events name targets by pattern.file_index.
        pattern = apply_visit_order(pattern, plant, cfg)
        self.requested_cfg = cfg
        self.plan: Optional[PatternPlan] = None
        candidates = candidate_configs(cfg)
        if len(candidates) > 1 and _same_route_limits(plant, [c for _, c in candidates]):
            candidates = candidates[:1]     # a cap that binds nowhere: the plans are the same
        if len(candidates) > 1:
            # pattern_plan: every candidate on the order fixed above, the fastest plan kept;
            # this governor then commits exactly that plan's steps (same inputs, same run)
            self.plan = plan_pattern(candidates, lambda c: Governor(
                plant, replace(c, visit_order='given'), pattern), progress, always_summarize)
            cfg = self.plan.config
        self.plant, self.cfg, self.pattern = plant, cfg, pattern
        timing = plant.timing
        self.nf, self.horizon_n = timing.nf, timing.horizon_n
        self.tf_s, self.ts_s = timing.tf_s, timing.ts_s
        self.n_fir = cfg.n_fir
        if self.n_fir < self.nf:
            raise ParamError(f'governor.n_fir ({self.n_fir}) must be >= timing.nf ({self.nf}):'
                             ' the FIR window must span at least two coarse periods')
        self.models = tuple(AxisFeasibilityModel.from_plant(plant, a, cfg.delta_pos_m,
                                                            cfg.delta_vel_mps) for a in AXES)
        for name, m in zip(AXES, self.models):
            if not cfg.delta_pos_m < m.stroke_bound_m:
                raise ParamError(
                    f'governor.delta_pos_m ({cfg.delta_pos_m}) must be below the tightened fine'
                    f' stroke of axis {name} (d = {m.stroke_bound_m:.6g} m, eq. 19)')
            if not cfg.delta_vel_mps < m.v_max_mps:
                raise ParamError(f'governor.delta_vel_mps ({cfg.delta_vel_mps}) must be below '
                                 f'coarse.{name}.v_max_mps ({m.v_max_mps})')
        self.checker = ChainChecker(self.models)
        self._search_cfg = SpeedSearchConfig(cfg.min_speed_scale, cfg.scale_growth,
                                             cfg.lookahead_rel_tol, cfg.max_slowdown_iters)
        # Per-step box sizing: at rest, box(m) can be no smaller than |beta| B_vel dv(m-1)
        # (Prop. 1's rp - rv rows, beta = a01 / B_pos - a11 / B_vel); a box shrinks by half
        # of that per step, so that the step keeps half of the slack.
        self._box_shrink = np.array([
            0.5 * (1.0 + abs(m.a[0, 1] * m.b[1] / m.b[0] - m.a[1, 1])) for m in self.models])
        rest = np.zeros((2, ROW_WIDTH))
        rest[:, 12:14] = cfg.delta_vel_mps
        bad = self.checker.first_violation(rest)
        if bad is not None:
            name = AXES[bad[1]]
            raise ParamError(
                f'governor.delta_vel_mps ({cfg.delta_vel_mps}) is too large for the coarse '
                f'torque limit of axis {name}: the terminal box at rest cannot be kept '
                f'(Prop. 1; from coarse.{name}.u_max_nm, coarse.{name}.gain_n_per_nm, '
                f'coarse.{name}.inertia_kg, coarse.{name}.damping_nspm, '
                f'governor.delta_pos_m, timing.ts_s)')
        reach = pattern_reach_m(plant, cfg)
        for i, p in enumerate(pattern.targets_m):
            for ax in range(2):
                if abs(p[ax]) > reach[ax]:
                    raise PatternError(
                        f'{pattern.source}: target {pattern.file_index[i]}: {AXES[ax]}={p[ax]} m '
                        f'is outside the governor reach +-{reach[ax]:.6g} m '
                        '(coarse stroke - delta_pos)')
        v_ref, a_ref = route_limits(plant, cfg, self.models)
        self.route = Route.build(pattern.targets_m, pattern.dwell_s, v_ref, a_ref)
        self.taps = fir_taps(self.n_fir)
        self._soft_stop_s = cfg.soft_stop_factor * self.n_fir * self.tf_s
        self._ahead_s = cfg.lookahead_steps * self.ts_s if cfg.speed_search == 'lookahead' \
            else 0.0
        self._setup_fir_matrices(max(self._soft_stop_s, float(np.max(v_ref) / np.min(a_ref)))
                                 + self._ahead_s)
        self._t_new = np.arange(1, self.nf + 1) * self.tf_s
        self._t_tail = np.arange(1, self.n_brake + 1) * self.tf_s
        self._init_state()

    def cruise_cap_mps(self, factor: float = 1.0) -> np.ndarray:
        """
        Return factor x the fastest ref speed per axis that eq. 19 admits in a steady cruise [m/s].

        A ref moving at v for a whole window has ref_max(m) - ref_min(m) = v Ts, and ys_bar
        (a symmetric FIR passes a ramp unchanged) equals ref at the samples, so eq. 19,
        |ref_max(m) - ys_bar(m-1)| + delta_pos <= d, needs v Ts <= d - delta_pos. A faster
        cruise can pass only while ys_bar leads ref; planned as a speed limit it only lets
        the greedy speed search commit speeds that the stopping tails must then shed.
        """
        return _cruise_cap_mps(self.models, self.cfg, self.ts_s, factor)

    def hold_cap_mps(self) -> np.ndarray:
        """
        Return the ref speed per axis the fine stage can follow under its command hold [m/s].

        A position command held over Tf ripples the fine stage's own acceleration by about
        w_f^2 |y_f'| Tf / 2 (docs/internals.md, Fine stage). What ref_accel_share leaves of
        a_max,f, (1 - share) a_max,f, is given to that ripple at the fine speed y_f' = ref' -
        y_s', which is about ref's speed (at an arrival ref rests and y_s' still carries the
        FIR-smoothed cruise speed): v <= 2 (1 - share) a_max,f / (w_f^2 Tf). It shapes the
        candidates only (the checks are the same), with the cruise cap (cruise_cap_factor 0
        turns both off); with the defaults it is 0.28 m/s, above the cruise cap, so it changes
        nothing there.
        """
        return _hold_cap_mps(self.plant, self.cfg)

    # ----------------------------------------------------------------------------- setup

    def _setup_fir_matrices(self, t_brake_max_s: float) -> None:
        nf, n_fir = self.nf, self.n_fir
        self.n_brake = int(math.ceil(t_brake_max_s / self.tf_s)) + 1
        self.j_tail = int(math.ceil((self.n_brake + 2 * n_fir + 1) / nf)) + 1
        rows = self.j_tail + 1
        width = self.j_tail * nf + 2 * n_fir + 1
        f = np.zeros((rows, width))
        for j in range(rows):
            f[j, j * nf:j * nf + 2 * n_fir + 1] = self.taps
        self._f = f
        cum = np.zeros((rows, width + 1))
        cum[:, :width] = np.cumsum(f[:, ::-1], axis=1)[:, ::-1]
        self._f_cum = cum
        self._c0 = 2 * n_fir - nf + 1                  # committed columns of the window
        self._c_hold = self._c0 + nf + self.n_brake    # first column where the tail holds
        self._rows_committed = (self._c0 - 1) // nf + 1
        # Periods M + j, j = 0 .. j_tail, of a candidate for step M; sample offsets counted
        # from tick (M-1) Nf: committed 0..N_fir, candidate, braking, then the hold.
        self._n_cp = n_fir // nf                       # periods made of committed ticks only
        self._j_hold = (n_fir + nf + self.n_brake) // nf + 1   # first period that only holds
        self._n_var_committed = n_fir - self._n_cp * nf + 1

    def _init_state(self) -> None:
        nf, n_fir = self.nf, self.n_fir
        p0 = self.route.targets_m[0]
        self._ref = _Store(-(n_fir + nf), 6)
        init = np.zeros((2 * n_fir + nf + 1, 6))
        init[:, :2] = p0
        self._ref.append(init)                          # ticks -(N_fir + Nf) .. N_fir
        ys0 = self.taps @ self._ref.view(-n_fir, n_fir + 1)[:, :2]
        # pos(2), vel(2), ref_max(2), ref_min(2), ref(2), chord deviation w(2)
        self._boxes = _Store(0, ROW_WIDTH)
        # ..., delta_vel of the box(2)
        self._boxes.append(np.concatenate([ys0, [0.0, 0.0], p0, p0, p0, [0.0, 0.0],
                                           [self.cfg.delta_vel_mps] * 2])[None, :])
        self.k = 0
        self._cursor = RefCursor(0, 0.0, 0.0, True,
                                 max(0.0, float(self.route.dwell_s[0]) - n_fir * self.tf_s))
        self._arrivals: list[tuple[float, int]] = [(0.0, 0)]
        self._final_rest_tick: Optional[int] = None
        self._done_time_s: Optional[float] = None
        self._finish_step: Optional[int] = None
        self._finished = False
        self._stalled = False
        self._stall_count = 0
        self._progress_mark = self._cursor
        self._last_scale = 1.0
        self._pending: list[GovernorEvent] = []
        self.evaluations = 0          # candidate profiles evaluated so far (for benchmarks)
        # The verified stopping tail of step 0: hold on the first target.
        hold = stopping_plan(self._cursor, self.route)
        cand = self._evaluate(self._context(1), hold, self._cursor, [], 0.0)
        if not cand.ok:
            name = next((a for a in AXES if f'axis {a}' in cand.cause), 'x')
            raise ParamError(
                f'the first target cannot be held at rest: {cand.cause} (governor.delta_pos_m, '
                f'governor.delta_vel_mps, coarse.{name}.stroke_m, coarse.{name}.v_max_mps)')
        self._tail = _Tail(hold, 1, cand.rows)
        for m in range(1, self.horizon_n + 1):
            self._pending += self._commit(m, 0)[2]

    # ------------------------------------------------------------------------ candidates

    def _context(self, m: int) -> dict:
        """Everything about step m that does not depend on the candidate."""
        nf, n_fir = self.nf, self.n_fir
        i_fix = (m - 1) * nf + n_fir
        xc = self._ref.view(m * nf - n_fir, i_fix + 1)[:, :4]
        part = np.zeros((self.j_tail + 1, 4))
        r = self._rows_committed
        part[:r] = self._f[:r, :self._c0] @ xc
        committed = self._ref.view((m - 1) * nf, i_fix + 1)[:, :2].T   # (2, N_fir + 1)
        n_cp = self._n_cp
        blocks = committed[:, :n_cp * nf].reshape(2, n_cp, nf)
        ends = committed[:, nf:n_cp * nf + 1:nf]
        ref_max = np.maximum(blocks.max(axis=2), ends).T
        ref_min = np.minimum(blocks.min(axis=2), ends).T
        chord_dev = chord_deviation_m(blocks, ends).T
        prev_row = self._boxes.view(m - 1, m)[0]
        # rows M-1 and M of step M's own check: all but M's box centre and delta_vel are
        # the same for every candidate (filled per candidate in _evaluate)
        step_m = np.zeros((2, ROW_WIDTH))
        step_m[0] = prev_row
        step_m[1, 4:12] = np.concatenate([ref_max[0], ref_min[0], ends.T[0], chord_dev[0]])
        return {'m': m, 'i_fix': i_fix, 'part': part, 'ref_max': ref_max, 'ref_min': ref_min,
                'ref_end': ends.T, 'chord_dev': chord_dev,
                'var_committed': committed[:, n_cp * nf:], 'prev_row': prev_row,
                'box_sizes': self._box_sizes(prev_row[12:14]), 'step_m': step_m}

    def _evaluate(self, ctx: dict, plan: PiecewiseReference, end: RefCursor,
                  arrivals: list[tuple[float, int]], scale: float,
                  ahead: Optional[Callable[[], PiecewiseReference]] = None,
                  one_step: bool = True) -> _Candidate:
        """
        Sample a candidate and check step M, then M with a stopping tail: soft, else hard.

        The hard tail (brake at the full ref deceleration, docs/internals.md) is always
        tried when the soft one fails, so every candidate the hard tail alone would accept is
        accepted; the tail that passed becomes the fallback. A look-ahead tail (`ahead`,
        speed_plan; made by the callable only once step M has passed) is tried first; if it
        passes, the candidate is `ahead` with it as its fallback; if not, the soft and hard
        tails follow unless one_step is False.
        """
        nf = self.nf
        block = plan.sample_block(self._t_new)
        # x_bar(M..M+J) from the committed ticks and the candidate's (eq. 10); the tail adds on.
        head = ctx['part'] + self._f[:, self._c0:self._c0 + nf] @ block[:, :4]
        # rows M-1, M for each box size offered: the candidate's centre of box(M)
        step_m = np.repeat(ctx['step_m'][None], len(ctx['box_sizes']), axis=0)
        step_m[:, 1, :4] = head[0]
        step_m[:, 1, 12:14] = ctx['box_sizes']
        # step M does not depend on the tail; its box may take any of the sizes offered
        sizes = []
        bad = None
        for dv, why in zip(ctx['box_sizes'], self.checker.first_violations(step_m)):
            if why is None:
                sizes.append(dv)
            bad = bad or why
        if not sizes:
            return _Candidate(False, scale, block, None, None, end, arrivals,
                              self._cause(ctx['m'], bad))
        ctx = {**ctx, 'sizes': sizes}
        if ahead is not None:
            cand = self._with_tail(ctx, block, head, end, arrivals, scale, ahead())
            if cand.ok or not one_step:
                return replace(cand, ahead=cand.ok)
        cand = None
        if self._soft_stop_s > 0.0 and end.v_mps != 0.0 and not end.arrived:
            cand = self._with_tail(ctx, block, head, end, arrivals, scale,
                                   stopping_plan(end, self.route, self._soft_stop_s))
            if cand.ok:
                return cand
        hard = self._with_tail(ctx, block, head, end, arrivals, scale,
                               stopping_plan(end, self.route))
        return hard if (hard.ok or cand is None) else cand

    def _box_sizes(self, prev_mps: np.ndarray) -> list[np.ndarray]:
        """
        Return the delta_vel (2,) [m/s] that box(M) may take after box(M-1) of size prev_mps.

        Fixed box (governor.delta_vel_max_factor 1): delta_vel only. Per-step sizing (issue
        13.2): first one step back toward delta_vel (a box shrinks when it can, by _box_shrink:
        half of what Prop. 1 allows at rest), then the same size, then BOX_GROWTH larger (at
        most delta_vel_max_factor x delta_vel). Each is checked exactly (ChainChecker has the
        sizes of both boxes in its rows); the first that passes is kept.
        """
        base, top = self.cfg.delta_vel_mps, self.cfg.delta_vel_top_mps
        prev = np.asarray(prev_mps, dtype=float)
        if top <= base:
            return [np.full(2, base)]
        out = []
        for dv in (np.maximum(base, prev * self._box_shrink), prev,
                   np.minimum(top, prev * BOX_GROWTH)):
            if not any(np.array_equal(dv, o) for o in out):
                out.append(dv.copy())
        return out

    def _cause(self, m: int, bad: tuple[int, int, Violation]) -> str:
        row, axis, what = bad
        where = 'step' if row == 1 else 'stopping tail at step'
        return f'{where} {m + row - 1}, axis {AXES[axis]}: {_VIOLATION_TEXT[what]}'

    def _with_tail(self, ctx: dict, block: np.ndarray, head: np.ndarray, end: RefCursor,
                   arrivals: list[tuple[float, int]], scale: float,
                   tail: PiecewiseReference) -> _Candidate:
        """Add a stopping tail to a candidate (eq. 10), bound it (eq. 18), check every step."""
        nf, n_brake = self.nf, self.n_brake
        hold = tail.hold_position()
        tail_block = np.zeros((n_brake, 6))
        moving = int(np.searchsorted(self._t_tail, tail.hold_start_s(), side='left'))
        if moving:
            tail_block[:moving] = tail.sample_block(self._t_tail[:moving])
        tail_block[moving:, 0:2] = hold             # the hold's samples, bit for bit
        # Step rows M-1 .. M+J: box centre and velocity (eq. 10), period bounds (eq. 18).
        rows = np.empty((self.j_tail + 2, ROW_WIDTH))
        rows[0] = ctx['prev_row']
        np.matmul(self._f[:, self._c0 + nf:self._c_hold], tail_block[:, :4], out=rows[1:, :4])
        rows[1:, :4] += head
        rows[1:, :2] += self._f_cum[:, self._c_hold, None] * hold
        n_c, n_cp, j_h = self._n_var_committed, self._n_cp, self._j_hold
        var = np.empty((2, (j_h - n_cp) * nf + 1))      # axis-major: fast block reductions
        var[:, :n_c] = ctx['var_committed']
        var[:, n_c:n_c + nf] = block[:, :2].T
        var[:, n_c + nf:n_c + nf + n_brake] = tail_block[:, :2].T
        var[:, n_c + nf + n_brake:] = hold[:, None]
        blocks = var[:, :-1].reshape(2, j_h - n_cp, nf)
        ends = var[:, nf::nf]
        rows[1:1 + n_cp, 4:6] = ctx['ref_max']
        rows[1:1 + n_cp, 6:8] = ctx['ref_min']
        rows[1:1 + n_cp, 8:10] = ctx['ref_end']
        rows[1:1 + n_cp, 10:12] = ctx['chord_dev']
        rows[1 + n_cp:1 + j_h, 4:6] = np.maximum(blocks.max(axis=2), ends).T
        rows[1 + n_cp:1 + j_h, 6:8] = np.minimum(blocks.min(axis=2), ends).T
        rows[1 + n_cp:1 + j_h, 8:10] = ends.T
        rows[1 + n_cp:1 + j_h, 10:12] = chord_deviation_m(blocks, ends).T
        rows[1 + j_h:, 4:6] = hold
        rows[1 + j_h:, 6:8] = hold
        rows[1 + j_h:, 8:10] = hold
        rows[1 + j_h:, 10:12] = 0.0
        bad = None
        for dv in ctx['sizes']:             # box(M) and its whole tail at one size
            rows[1:, 12:14] = dv
            bad = self.checker.first_violation(rows)
            if bad is None:
                break
        if bad is not None:
            return _Candidate(False, scale, block, rows[1:], tail, end, arrivals,
                              self._cause(ctx['m'], bad))
        if not (np.array_equal(rows[-1, :4], rows[-2, :4]) and not rows[-1, 2:4].any()):
            return _Candidate(False, scale, block, rows[1:], tail, end, arrivals,
                              'stopping tail does not come to rest within the checked steps')
        return _Candidate(True, scale, block, rows[1:], tail, end, arrivals)

    def _candidate(self, ctx: dict, scale: float) -> _Candidate:
        self.evaluations += 1
        bisect = self.cfg.speed_search == 'bisect'
        plan, end, arrivals = plan_reference(
            self._cursor, self.route, scale, self.nf * self.tf_s, bisect,
            self.tf_s if bisect and self.cfg.align_arrivals else 0.0)
        return self._evaluate(ctx, plan, end, arrivals, scale)

    def _candidate_ahead(self, ctx: dict, scale: float, one_step: bool) -> _Candidate:
        """Evaluate scale with the look-ahead tail first (speed_search 'lookahead')."""
        self.evaluations += 1
        cfg, ts = self.cfg, self.ts_s
        plan, _, arrivals = plan_reference(
            self._cursor, self.route, scale, ts + self._ahead_s, True,
            self.tf_s if cfg.align_arrivals else 0.0, 1.0)
        def ahead() -> PiecewiseReference:
            return continued_stopping_plan(plan, arrivals, self.route, ts, self._ahead_s,
                                           self._soft_stop_s)
        return self._evaluate(ctx, plan, plan.cursor_at(ts), [a for a in arrivals if a[0] <= ts],
                              scale, ahead, one_step)

    def _search(self, ctx: dict) -> tuple[Optional[_Candidate], Optional[_Candidate], int]:
        """
        Return (candidate to commit or None, the first candidate that failed or None, evals).

        'paper' (Algorithm 1): full speed, then sigma^i, i = 1..max_slowdown_iters, until one
        passes. 'bisect': first the top scale min(1, growth x last committed scale); if it
        fails, the largest feasible scale below it by bisection in log scale, bracketed by
        the last committed scale (or the slowest scale) below and the failed one above.
        """
        cfg = self.cfg
        if cfg.speed_search == 'lookahead':
            choice = lookahead_search(
                lambda scale, one_step: self._candidate_ahead(ctx, scale, one_step),
                self._last_scale, self._search_cfg)
            return choice.chosen, choice.first_failed, choice.evaluations
        if cfg.speed_search == 'paper':
            scale = 1.0
            first_fail: Optional[_Candidate] = None
            for i in range(cfg.max_slowdown_iters + 1):
                cand = self._candidate(ctx, scale)
                if cand.ok:
                    return cand, first_fail, i + 1
                first_fail = first_fail or cand
                scale *= cfg.slowdown_factor       # a_max,i+1 = sigma a_max,i (same for v)
            return None, first_fail, cfg.max_slowdown_iters + 1
        s_min = cfg.min_speed_scale
        prev = max(s_min, self._last_scale)
        hi = min(1.0, prev * cfg.scale_growth)
        top = self._candidate(ctx, hi)
        evals = 1
        if top.ok:
            return top, None, evals
        best: Optional[_Candidate] = None
        for probe in (prev, s_min):
            if probe >= hi or evals >= cfg.max_slowdown_iters:
                continue
            cand = self._candidate(ctx, probe)
            evals += 1
            if cand.ok:
                best = cand
                break
            hi = probe
        if best is None:
            return None, top, evals
        while evals < cfg.max_slowdown_iters and hi > best.scale * (1.0 + cfg.scale_rel_tol):
            cand = self._candidate(ctx, math.sqrt(best.scale * hi))
            evals += 1
            if cand.ok:
                best = cand
            else:
                hi = cand.scale
        return best, top, evals

    # --------------------------------------------------------------------------- commits

    def _accept(self, ctx: dict, cand: _Candidate) -> None:
        self._ref.append(cand.block)
        self._boxes.append(cand.rows[:1])
        self._tail = _Tail(cand.tail, ctx['m'] + 1, cand.rows[1:])
        self._cursor = cand.end
        t0 = ctx['i_fix'] * self.tf_s
        for t, j in cand.arrivals:
            self._arrivals.append((t0 + t, j))
            if j == self.route.last:
                n_first = int(np.searchsorted(self._t_new, t, side='left')) + 1
                self._final_rest_tick = ctx['i_fix'] + n_first
                self._done_time_s = t0 + t + float(self.route.dwell_s[j])

    def _follow_tail(self, ctx: dict) -> None:
        tail = self._tail
        if ctx['m'] != tail.first_step + tail.used:
            raise RuntimeError('stopping tail out of step')   # cannot happen: one per step
        f = tail.used
        t = (f * self.nf + np.arange(1, self.nf + 1)) * self.tf_s
        self._ref.append(tail.plan.sample_block(t))
        r = min(f, tail.rows.shape[0] - 1)        # past the end: the last row, at rest
        self._boxes.append(tail.rows[r:r + 1])
        tail.used += 1
        self._cursor = tail.plan.cursor_at((f + 1) * self.nf * self.tf_s)

    def _commit(self, m: int, k: int) -> tuple[GovernorStatus, float, list[GovernorEvent]]:
        """Commit step m (decided at coarse step k); return the status, scale and events."""
        ctx = self._context(m)
        events: list[GovernorEvent] = []
        if self._stalled:
            self._follow_tail(ctx)
            return GovernorStatus.STALLED, 0.0, events
        target = self._cursor.target
        cand, failed, evals = self._search(ctx)
        if cand is not None:
            self._accept(ctx, cand)
            self._last_scale = cand.scale
            if self._no_progress(k, target, events):
                return GovernorStatus.STALLED, 0.0, events
            if failed is not None:
                events.append(GovernorEvent(
                    EventKind.SLOWDOWN, k, target, cand.scale,
                    f'scale {failed.scale:.4g} fails at {failed.cause}; committed scale '
                    f'{cand.scale:.4g} after {evals} evaluation(s)'))
            status = GovernorStatus.NOMINAL if cand.scale == 1.0 else GovernorStatus.SLOWED
            return status, cand.scale, events
        self._follow_tail(ctx)
        events.append(GovernorEvent(
            EventKind.FALLBACK, k, target, 0.0,
            f'scale {failed.scale:.4g} fails at {failed.cause}; no feasible scale in {evals} '
            f'evaluation(s); following the verified stopping tail'))
        if self._no_progress(k, target, events):
            return GovernorStatus.STALLED, 0.0, events
        return GovernorStatus.FALLBACK, 0.0, events

    def _no_progress(self, k: int, target: int, events: list[GovernorEvent]) -> bool:
        """
        Count a committed step without progress toward the next target; True once STALLED.

        Progress is a new target reached, dwell held on one, or the path coordinate along the
        current move grown by PROGRESS_MIN_M since the last progress. So a commit -> fallback
        -> rest cycle that creeps (or does not move) ends in STALLED after stall_steps steps,
        whatever it commits on the way.
        """
        c = self._cursor
        mark = self._progress_mark
        if c.done(self.route):
            self._stall_count = 0
            return False
        if (c.target != mark.target or c.arrived != mark.arrived
                or c.dwell_left_s < mark.dwell_left_s
                or c.s_m >= mark.s_m + PROGRESS_MIN_M):
            self._progress_mark = c
            self._stall_count = 0
            return False
        self._stall_count += 1
        if self._stall_count <= self.cfg.stall_steps:
            return False
        self._stalled = True
        events.append(GovernorEvent(
            EventKind.STALLED, k, target, 0.0,
            f'{self._stall_count} steps without {PROGRESS_MIN_M:g} m of progress toward '
            f'target {c.target} (at {c.s_m:.9g} m of {self.route.distance_m[c.target]:.9g} m '
            f'of its move)'))
        return True

    # ------------------------------------------------------------------------------ step

    def step(self) -> CoarseStep:
        """Commit step k + N + 1 and return everything published for coarse step k."""
        k, nf, n = self.k, self.nf, self.horizon_n
        status, scale, events = self._commit(k + n + 1, k)
        if self._pending:
            events = self._pending + events
            self._pending = []
        t_end = (k + 1) * self.ts_s
        while self._arrivals and self._arrivals[0][0] < t_end:
            t, j = self._arrivals.pop(0)
            events.append(GovernorEvent(EventKind.TARGET_REACHED, k, j, scale,
                                        f'ref on target {j} at t = {t:.6f} s'))
        if self._finished:
            status = GovernorStatus.FINISHED
        elif self._stalled:
            status = GovernorStatus.STALLED
        elif (self._final_rest_tick is not None and k * nf - self.n_fir >= self._final_rest_tick
              and k * self.ts_s >= self._done_time_s - 1e-9 * self.ts_s):
            if self._finish_step is None:
                self._finish_step = k + self.cfg.settle_steps
            if k >= self._finish_step:
                self._finished = True
                status = GovernorStatus.FINISHED
                events.append(GovernorEvent(EventKind.FINISHED, k, self.route.last, scale,
                                            'the reference visited every target and is at '
                                            'rest, ys_bar too; the stages\' arrival is judged '
                                            'on their measured states'))
        ref = self._ref.view(k * nf, (k + 1) * nf)
        boxes = self._boxes.view(k + 1, k + n + 2)
        axes = []
        for ax, model in enumerate(self.models):
            axes.append(AxisHorizon(
                ys_bar_m=boxes[:n, ax].copy(), ref_max_m=boxes[:, 4 + ax].copy(),
                ref_min_m=boxes[:, 6 + ax].copy(),
                terminal=np.array([boxes[n - 1, ax], boxes[n - 1, 2 + ax]]),
                delta_pos_m=model.delta_pos_m, delta_vel_mps=float(boxes[n - 1, 12 + ax]),
                stroke_bound_m=model.stroke_bound_m, ref_pos_m=boxes[:n, 8 + ax].copy(),
                chord_dev_m=boxes[:, 10 + ax].copy()))
        nxt = self._ref.view((k + 1) * nf, (k + 1) * nf + 1)[0]   # next period's first sample
        out = CoarseStep(k=k, ref_pos_m=ref[:, 0:2].copy(), ref_vel_mps=ref[:, 2:4].copy(),
                         ref_acc_mps2=ref[:, 4:6].copy(), ref_max_m=boxes[0, 4:6].copy(),
                         ref_min_m=boxes[0, 6:8].copy(),
                         horizon=CoarseHorizon(k, axes[0], axes[1]), status=status,
                         speed_scale=scale, events=tuple(events),
                         next_ref_pos_m=nxt[0:2].copy(), next_ref_vel_mps=nxt[2:4].copy())
        if not self.pattern.in_file_order:
            out = replace(out, events=tuple(self._in_file_terms(e) for e in out.events))
        self.k = k + 1
        self._ref.drop_before(min((k + 1) * nf, (k + n + 2) * nf - self.n_fir) - nf)
        self._boxes.drop_before(k + 1)
        return out

    def _in_file_terms(self, event: GovernorEvent) -> GovernorEvent:
        """Return the event with its target named by the index in the pattern file."""
        j = event.target_index
        if j < 0:
            return event
        row = int(self.pattern.file_index[j])
        cause = event.cause.replace(f'target {j} ', f'target {row} (visit {j}) ')
        return replace(event, target_index=row, cause=cause)

    # ------------------------------------------------------------------------ inspection

    @property
    def finished(self) -> bool:
        """Return True once FINISHED has been reported."""
        return self._finished

    @property
    def stalled(self) -> bool:
        """Return True once STALLED has been reported."""
        return self._stalled

    @property
    def planned_done_s(self) -> Optional[float]:
        """Return when ref rests on the last target plus its dwell [s], once committed."""
        return None if self._done_time_s is None else float(self._done_time_s)

    @property
    def committed_until_s(self) -> float:
        """Return the time of the last committed ref sample [s]."""
        return (self._ref.end - 1) * self.tf_s

    @property
    def start_hold_s(self) -> float:
        """Return how long ref rests on the first target before it may move [s]."""
        return self.n_fir * self.tf_s
