"""Governor parameters (group `governor.*` of the params YAML): FIR, terminal box, slowdown."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dualstage_common.params import param_field, ParamError, ParamGroup
from dualstage_common.params import validate_fields

SPEED_SEARCHES = ('bisect', 'paper', 'lookahead')
VISIT_ORDERS = ('given', 'optimized')


@dataclass(frozen=True)
class GovernorConfig(ParamGroup):
    """
    Reference governor settings (Sec. 3 of the paper).

    n_fir: the FIR half window N_fir in fine ticks (eq. 10). The default 100 (0.1 s at
    Tf = 1 ms) balances the two ways the coarse reference fails: a short window lets ys_bar
    jerk too hard for the exact reachability test of the terminal boxes (Prop. 1 leaves a
    slack of about delta_vel (b/J) Ts^2 / 6 per step: 52 um with the default damping of
    300 N s/m on 30 kg, 3.5 um with 20 N s/m), a long one makes ys_bar lag ref when ref
    stops (about 0.18 N_fir Tf times the ref speed), which eq. 19 turns into a lower speed.
    Measured on config/patterns/grid.csv (80 targets), inspection time: N_fir 100: 14.7 s,
    150: 17.8 s; with 20 N s/m of damping N_fir 250 was best (21.2 s). The window must stay
    within the time scale of the pattern (a window much longer than a cell crossing averages
    several cells) and ref is generated
    N_fir Tf ahead of ys_bar, so the first move starts after N_fir Tf. It must be at least Nf
    (checked by the governor).

    speed_search: 'lookahead' (default; dualstage_governor.speed_plan) commits the largest
    scale whose own plan, continued for lookahead_steps coarse steps (or to its next arrival)
    and then stopped, passes every check: a planned cruise speed (the candidates keep the full
    acceleration, only the speed limit scales), searched from min(1, scale_growth x the last
    scale) down by bisection in log scale to lookahead_rel_tol; if no scale passes ahead, the
    top or the slowest scale that passes for one step as in 'bisect'. Governor only (ref at the
    last target), grid / random, lookahead_steps 2: 12.48 / 22.93 s, 4: 12.56 / 23.32 s, 6:
    12.79 / 23.06 s, 16: 12.96 / 23.94 s; lookahead_rel_tol 0.1 (steps 4): 12.69 / 23.02 s.
    Candidates that scale the acceleration with the speed (as bisect's do) were slower
    without the cruise cap (an earlier variant of the search: grid 12.64 s with the cap,
    12.72 s without). The hold cap stays on without the cruise cap.
    'bisect' tries min(1, scale_growth x the last committed scale)
    and, if that fails, commits the largest feasible scale below it found by bisection in log
    scale (eq. 20 maximises the distance covered in the new segment; the scale is its
    monotone proxy); 'paper' runs Algorithm 1 as printed, scales sigma^i for i = 0, 1, ...
    from full speed at every step. Both stop after max_slowdown_iters slowdown evaluations and
    then follow the verified stopping tail; the slowest scale either tries is
    slowdown_factor ** max_slowdown_iters. In 'bisect' a start faster than the new limit sheds
    the excess at the full ref deceleration (a slowdown must be able to slow down quickly).

    cruise_cap_factor (0, the default since issue 13: off): the ref speed limit of each axis
    becomes
    min(v_ref, factor (d - delta_pos) / Ts), the fastest steady cruise that eq. 19 admits
    (Governor.cruise_cap_mps); the acceleration limit stays a_ref. Without it the speed scale
    lowers the speed and the acceleration together, and the search keeps committing speeds
    that no stopping tail can shed later (deep slowdowns, slow recoveries). A tighter ref
    limit only: every check stays as it is. Ref at the last target, governor only, on
    grid / dense_grid / random / sparse_jumps of config/patterns/ (with align_arrivals,
    scale_growth 2, scale_rel_tol 0.3; per-period rows, before issue 13): factor 1.0: 12.68 /
    10.44 / 26.15 / 13.06 s, 0.95: 12.37 / 10.14 / 25.37 / 12.14 s, 0.9: 12.39 / 9.88 /
    23.82 / 11.86 s, off: 12.99 / 12.65 / 25.83 / 12.06 s; the previous defaults (no cap, no
    alignment, scale_growth 1.4, scale_rel_tol 0.1): 14.67 / 16.01 / 28.12 / 12.78 s. Below 1
    the cap does eq. 19's work and most slowdowns fail Prop. 1 instead (the default scenario
    keeps the paper's regime, eq. 19 first, at 1.0).

    plan_cruise_cap_factor (1.0; dualstage_governor.pattern_plan): the governor's decisions
    depend only on the pattern and the parameters (ref and ys_bar, never a measurement), so
    the whole run can be planned before it starts. With a factor f > 0 other than
    cruise_cap_factor (and speed_search not 'paper') the governor first plans the pattern
    twice, with cruise_cap_factor and with f (the capped plan), each to the time its ref
    rests on the last target plus its dwell, and then runs the faster plan (ties: the capped
    one: the cap is removed only where that makes the plan faster). So the default (no cap)
    is never slower than the capped governor (cruise_cap_factor f, one plan), by
    construction. Planning costs about two governor-only runs before step 0.

    align_arrivals ('bisect' only): every move's final deceleration and its arrival fall on
    fine ticks (profile._tick_aligned_phases), dwells are held to the next tick. The fine
    stage's tick-mean feedforward cannot follow an acceleration step inside a tick; at a
    zero-dwell target the step is the deceleration plus the next acceleration (up to
    2 a_ref with the cruise cap) and the default grid run, unaligned, had a beam error of
    up to 31 um and only 54 of 80 targets within sim.target_tol_m (10 um) at the arrival
    tick; aligned: 80/80. It costs at most a few ticks per move.

    visit_order: 'given' (default) plans the targets in the order of the file; 'optimized'
    first reorders them (dualstage_governor.visit_order) into the open path from the file's
    first target that is shortest in the dual-stage move time model there (moves within the
    fine field are cheap). Arrivals and events still name each target by its index in the
    file (Pattern.file_index).

    soft_stop_factor: the governor prefers a stopping tail that brakes over
    soft_stop_factor N_fir Tf (gentle on ys_bar) and falls back to the full-deceleration tail
    of docs/internals.md; without it (0) the same serpentine takes 28 s instead of 8.2 s.
    """

    PREFIX: ClassVar[str] = 'governor.'

    n_fir: int = param_field(100, 'FIR half window N_fir [fine ticks] (eq. 10)', lb=1,
                             ub=100000)
    delta_pos_m: float = param_field(0.003, 'delta_pos: terminal box half width in position '
                                     '(eq. 14) [m] (paper: 0.003)', lb=0.0, lb_open=True,
                                     ub=1.0)
    delta_vel_mps: float = param_field(0.05, 'delta_vel: terminal box half width in velocity '
                                       '(eq. 14) [m/s] (paper: 0.05)', lb=0.0, lb_open=True,
                                       ub=10.0)
    delta_vel_max_factor: float = param_field(
        3.0, 'per-step sizing of the terminal box (issue 13.2): delta_vel of each committed '
        'box may grow (x1.5 per step) up to this factor x delta_vel [-] when a candidate '
        'fails Prop. 1 with the previous size, and shrinks back toward delta_vel; every size '
        'is checked exactly; 1: the fixed box of delta_vel', lb=1.0, ub=100.0)
    slowdown_factor: float = param_field(0.9, 'sigma_sd: slowdown factor of Algorithm 1 '
                                         '(paper: 0.9), 0 < sigma < 1', lb=0.0, lb_open=True,
                                         ub=1.0)
    max_slowdown_iters: int = param_field(60, 'bound on slowdown evaluations per coarse step',
                                          lb=1, ub=1000)
    speed_search: str = param_field('lookahead', 'lookahead: largest speed scale whose plan '
                                    'stays feasible for lookahead_steps; bisect: largest '
                                    'feasible speed scale for one step; paper: Algorithm 1 '
                                    '(sigma^i)', choices=SPEED_SEARCHES)
    lookahead_steps: int = param_field(
        4, 'coarse steps a candidate\'s own plan must stay feasible before it stops, or up '
        'to its next arrival (lookahead only; dualstage_governor.speed_plan) [-]', lb=0,
        ub=1000)
    lookahead_rel_tol: float = param_field(
        0.03, 'the look-ahead search stops when hi/lo <= 1 + tol [-] (lookahead only)',
        lb=0.0, lb_open=True, ub=1.0)
    scale_rel_tol: float = param_field(0.3, 'bisection stops when hi/lo <= 1 + tol [-] '
                                       '(bisect only)', lb=0.0, lb_open=True, ub=1.0)
    scale_growth: float = param_field(2.0, 'largest factor by which the committed speed scale '
                                      'may grow from one coarse step to the next [-] '
                                      '(bisect only)', lb=1.0, ub=1000.0)
    cruise_cap_factor: float = param_field(
        0.0, 'ref speed limit per axis: min(v_ref, factor (d - delta_pos) / Ts), the steady '
        'cruise of the per-period stroke rows, and (bisect) the fine stage\'s hold cap '
        '(Governor.hold_cap_mps); 0: off (lookahead keeps the hold cap) [-]', lb=0.0, ub=10.0)
    plan_cruise_cap_factor: float = param_field(
        1.0, 'whole-pattern planning (issue 13.3, dualstage_governor.pattern_plan): before '
        'the run the governor plans the pattern with its own cruise_cap_factor and with this '
        'one, and runs the plan whose ref is on the last target (plus its dwell) first; ties '
        'run the capped plan; 0, or equal to cruise_cap_factor, or speed_search paper: one '
        'plan [-]',
        lb=0.0, ub=10.0)
    align_arrivals: bool = param_field(
        True, 'final deceleration and arrival of every move on fine ticks (bisect only)')
    soft_stop_factor: float = param_field(
        1.0, 'braking time of the preferred (soft) stopping tail in units of N_fir Tf; the '
        'full-deceleration tail is the backup; 0: full-deceleration tail only [-]', lb=0.0,
        ub=100.0)
    visit_order: str = param_field(
        'given', 'given: the targets in file order; optimized: reordered (from the first '
        'target, open path) to the shortest dual-stage move time', choices=VISIT_ORDERS)
    ref_accel_share: float = param_field(
        0.45, 'share of the fine target\'s acceleration budget a_max,f - a_bound,s that ref '
        'may use [-]; the rest is the headroom the fine stage needs under the 1/Tf command '
        'hold (ripple w_f^2 |y_f\'| Tf / 2, damping, phase changes) to follow its target '
        'exactly at the ticks without its own acceleration passing a_max,f', lb=0.0,
        lb_open=True, ub=1.0)
    stall_steps: int = param_field(400, 'coarse steps without progress toward the next '
                                   'target (1 um along the move, a new target or dwell) '
                                   'before the governor reports STALLED', lb=1, ub=10000000)
    settle_steps: int = param_field(0, 'coarse steps the reference horizon must stay at rest '
                                    'on the last target before FINISHED', lb=0, ub=100000)

    def __post_init__(self) -> None:
        validate_fields(self)
        if not self.slowdown_factor < 1.0:
            raise ParamError(f'GovernorConfig.slowdown_factor: must be < 1, got '
                             f'{self.slowdown_factor!r}')

    @property
    def delta_vel_top_mps(self) -> float:
        """Return the largest delta_vel a terminal box may take [m/s] (per-step sizing)."""
        return self.delta_vel_mps * self.delta_vel_max_factor

    @property
    def min_speed_scale(self) -> float:
        """Return the slowest speed scale a slowdown tries, sigma ** max_slowdown_iters."""
        return self.slowdown_factor ** self.max_slowdown_iters
