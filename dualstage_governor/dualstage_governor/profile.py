"""
Bang-bang (trapezoidal velocity) sub-trajectories of ref between targets (eq. 8-9).

Each move j-1 -> j runs along the straight segment between the two targets, parametrised by
a path coordinate S in [0, d], d the larger axis distance (eq. 9): ref = P(j-1) + u S with
u = (P(j) - P(j-1)) / d, so max |u_axis| = 1, both axes arrive together and the axis that
moves the farther follows eq. 8 exactly. Path limits are the largest that keep every axis
within its own ref limits (|u_axis| v_path <= v_ref,axis; same for a); with equal axis
limits they are the limits of eq. 8 themselves. Moves may start with a non-zero velocity
(a slowdown re-plans a moving reference) and each target is held for its dwell.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
import enum
import math
from typing import Sequence

import numpy as np

from dualstage_common.plant_config import AXES, PlantConfig

# Relative slack accepted when the deceleration needed to stop on a target exceeds the limit
# only through rounding of a previous plan (the plan then brakes at the limit).
_DECEL_ROUNDING = 1e-9


def bang_bang_times(distance_m: float, v_max_mps: float,
                    a_max_mps2: float) -> tuple[float, float, float]:
    """
    Return (t1, t2, t3) [s] of a rest-to-rest move over distance_m (eq. 8).

    t1: end of the acceleration, t2: start of the deceleration, t3: arrival. The velocity
    limit is reached only if distance_m > v_max^2 / a_max.
    """
    if distance_m < 0 or not v_max_mps > 0 or not a_max_mps2 > 0:
        raise ValueError('need distance >= 0 and positive limits')
    if distance_m <= v_max_mps ** 2 / a_max_mps2:
        t1 = math.sqrt(distance_m / a_max_mps2)
        return t1, t1, 2.0 * t1
    t1 = v_max_mps / a_max_mps2
    t2 = t1 + (distance_m / v_max_mps - v_max_mps / a_max_mps2)
    return t1, t2, t2 + t1


def move_phases(s0_m: float, v0_mps: float, goal_m: float, v_lim_mps: float,
                a_acc_mps2: float, a_dec_max_mps2: float,
                a_slow_mps2: float = 0.0) -> list[tuple[float, float]]:
    """
    Return the time-optimal phases (duration [s], acceleration [m/s^2]) from (s0, v0) to goal.

    The move ends at goal with zero velocity, accelerates at a_acc_mps2, never exceeds
    v_lim_mps (a start above it first decelerates to it) and decelerates at
    max(a_acc, just what is needed to stop on goal), never more than a_dec_max_mps2 >= a_acc.
    A start above v_lim comes down to it at max(that deceleration, a_slow_mps2) (a slowdown
    may want to shed speed quickly). From rest with a_acc = a_dec_max it is eq. 8. A start that
    moves away from goal, or too fast to stop on it, first brakes to rest at a_dec_max and
    then moves back.
    """
    if not (v_lim_mps > 0 and a_acc_mps2 > 0 and a_dec_max_mps2 >= a_acc_mps2):
        raise ValueError('need v_lim > 0 and 0 < a_acc <= a_dec_max')
    phases: list[tuple[float, float]] = []
    rem = goal_m - s0_m
    if v0_mps != 0.0 and (v0_mps * rem < 0.0 or v0_mps * v0_mps >
                          2.0 * a_dec_max_mps2 * abs(rem) * (1.0 + _DECEL_ROUNDING)):
        t_brake = abs(v0_mps) / a_dec_max_mps2
        phases.append((t_brake, -math.copysign(a_dec_max_mps2, v0_mps)))
        s0_m += 0.5 * v0_mps * t_brake
        v0_mps = 0.0
        rem = goal_m - s0_m
    if rem == 0.0:
        return phases
    sgn = 1.0 if rem > 0.0 else -1.0
    w0, dist = abs(v0_mps), abs(rem)
    a_dec = max(a_acc_mps2, min(a_dec_max_mps2, w0 * w0 / (2.0 * dist)))
    if w0 > v_lim_mps:
        # Slow down to the (new) velocity limit, cruise, brake onto the goal.
        a1 = min(a_dec_max_mps2, max(a_dec, a_slow_mps2))
        rem2 = dist - (w0 * w0 - v_lim_mps * v_lim_mps) / (2.0 * a1)
        a3 = max(a_acc_mps2, min(a_dec_max_mps2, v_lim_mps * v_lim_mps / (2.0 * rem2))) \
            if rem2 > 0.0 else a_dec_max_mps2
        cruise = max(0.0, rem2 - v_lim_mps * v_lim_mps / (2.0 * a3))
        seq = [((w0 - v_lim_mps) / a1, -sgn * a1), (cruise / v_lim_mps, 0.0),
               (v_lim_mps / a3, -sgn * a3)]
    else:
        vp2 = (2.0 * a_acc_mps2 * a_dec * dist + a_dec * w0 * w0) / (a_acc_mps2 + a_dec)
        vp = max(w0, min(v_lim_mps, math.sqrt(vp2)))
        d_acc = (vp * vp - w0 * w0) / (2.0 * a_acc_mps2)
        d_dec = vp * vp / (2.0 * a_dec)
        cruise = dist - d_acc - d_dec
        cruise = cruise if cruise > 1e-12 * dist else 0.0     # rounding, not a cruise
        seq = [((vp - w0) / a_acc_mps2, sgn * a_acc_mps2), (cruise / vp if vp > 0 else 0.0, 0.0),
               (vp / a_dec, -sgn * a_dec)]
    phases.extend(p for p in seq if p[0] > 0.0)
    return phases


def _tick_aligned_phases(s0_m: float, v0_mps: float, goal_m: float, v_lim_mps: float,
                         a_acc_mps2: float, a_dec_max_mps2: float, t_start_s: float,
                         tick_s: float, phases: list[tuple[float, float]],
                         ) -> list[tuple[float, float]]:
    """
    Return phases like `phases` (from move_phases) whose last two switches fall on ticks.

    The deceleration onto the goal starts at a tick and the arrival is a tick (times counted
    from the plan's origin, itself a tick; t_start_s is when this move starts). The shape is
    kept: a first phase from v0 to a cruise velocity v_c (at a_acc up, or at a_dec_max down),
    a cruise, a constant deceleration to rest on the goal. For an arrival tick K and a
    deceleration of n ticks starting at t_s, the distance covered is
    -(v_c - v0)^2 / (2 a1) + v_c (t_s + n tick / 2) (a1 the signed first-phase acceleration),
    solved for v_c on its increasing branch; a solution is used if it keeps every limit of
    move_phases (|a1| as above, v_c <= v_lim, deceleration <= a_dec_max, the first phase
    within t_s). K is tried from the first tick at or after the time-optimal arrival, a few
    ticks on; otherwise (or for a start moving away or too fast to stop) `phases` is returned.
    Why: the fine stage's tick-mean feedforward cannot follow an acceleration step inside a
    tick; at a zero-dwell target that step is the whole deceleration plus the next move's
    acceleration, and an arrival between ticks shows it as beam error at the arrival tick.
    """
    rem = goal_m - s0_m
    if rem == 0.0 or not phases or not tick_s > 0.0:
        return phases
    sgn = 1.0 if rem > 0.0 else -1.0
    dist, w0 = abs(rem), v0_mps * sgn
    if w0 < 0.0 or w0 * w0 > 2.0 * a_dec_max_mps2 * dist:
        return phases
    t_opt = sum(d for d, _ in phases)
    t3_opt = phases[-1][0]
    k0 = int(math.ceil((t_start_s + t_opt) / tick_s - 1e-9))
    n3_base = max(1, int(math.ceil(t3_opt / tick_s - 1e-9)))
    tol = 1.0 + 1e-12
    for k_arr in range(k0, k0 + 4):
        for n3 in (n3_base, n3_base + 1, n3_base - 1, n3_base + 2):
            if n3 < 1:
                continue
            t3 = n3 * tick_s
            t_s = k_arr * tick_s - t3 - t_start_s
            if t_s < 0.0:
                continue
            c = t_s + 0.5 * t3
            if dist >= w0 * c:            # speed up (or keep w0): a1 = +a_acc
                a1 = a_acc_mps2
                disc = c * c - 2.0 * (dist - w0 * c) / a1
                if disc < 0.0:
                    continue
                x = a1 * (c - math.sqrt(disc))
                v_c = w0 + x
            else:                          # slow down first: a1 = -a_dec_max
                a1 = -a_dec_max_mps2
                disc = c * c - 2.0 * (w0 * c - dist) / a_dec_max_mps2
                if disc < 0.0:
                    continue
                x = -a_dec_max_mps2 * (c - math.sqrt(disc))
                v_c = w0 + x
            t1 = x / a1 if x != 0.0 else 0.0
            if not (v_c > 0.0 and 0.0 <= t1 <= t_s and v_c <= v_lim_mps * tol
                    and v_c / t3 <= a_dec_max_mps2 * tol):
                continue
            out = [(t1, sgn * a1), (t_s - t1, 0.0), (t3, -sgn * v_c / t3)]
            return [p for p in out if p[0] > 0.0]
    return phases


def ref_limits(plant: PlantConfig,
               accel_share: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the ref limits per axis (v [m/s] (2,), a [m/s^2] (2,)).

    v = v_max,f - v_max,s and a = accel_share (a_max,f - a_bound,s) (PlantConfig): the share
    below 1 is the headroom the fine stage needs to follow its target exactly at the ticks
    under the 1/Tf command hold (GovernorConfig.ref_accel_share).
    """
    if not 0.0 < accel_share <= 1.0:
        raise ValueError(f'accel_share must be in (0, 1], got {accel_share}')
    v = np.array([plant.ref_v_max_mps(a) for a in AXES])
    a = accel_share * np.array([plant.ref_a_max_mps2(a) for a in AXES])
    return v, a


@dataclass(frozen=True, eq=False)
class Route:
    """
    The targets in visit order with the geometry of each move j-1 -> j (index j >= 1).

    distance_m[j]: d of eq. 9; direction[j]: u (max-norm 1, zero for a zero-length move);
    v_path_mps[j], a_path_mps2[j]: the path limits at full speed (scale 1).
    """

    targets_m: np.ndarray      # (M, 2)
    dwell_s: np.ndarray        # (M,)
    distance_m: np.ndarray     # (M,)
    direction: np.ndarray      # (M, 2)
    v_path_mps: np.ndarray     # (M,)
    a_path_mps2: np.ndarray    # (M,)

    @classmethod
    def build(cls, targets_m: np.ndarray, dwell_s: np.ndarray, v_ref_mps: Sequence[float],
              a_ref_mps2: Sequence[float]) -> 'Route':
        """Build from targets (M, 2), dwell (M,) and the ref limits per axis."""
        t = np.asarray(targets_m, dtype=float)
        m = t.shape[0]
        dist = np.zeros(m)
        u = np.zeros((m, 2))
        vp = np.full(m, math.inf)
        ap = np.full(m, math.inf)
        for j in range(1, m):
            diff = t[j] - t[j - 1]
            d = float(np.max(np.abs(diff)))                       # eq. 9
            dist[j] = d
            if d == 0.0:
                continue
            u[j] = diff / d
            for ax in range(2):          # a tiny |u| gives a huge (inf) limit: not binding
                if u[j, ax] != 0.0:
                    with np.errstate(over='ignore'):
                        vp[j] = min(vp[j], v_ref_mps[ax] / abs(u[j, ax]))
                        ap[j] = min(ap[j], a_ref_mps2[ax] / abs(u[j, ax]))
        return cls(t, np.asarray(dwell_s, dtype=float), dist, u, vp, ap)

    @property
    def last(self) -> int:
        """Return the index of the last target."""
        return int(self.targets_m.shape[0]) - 1


@dataclass(frozen=True)
class RefCursor:
    """
    Where ref is along the route at one instant.

    Moving (arrived False): along move `target` (from target-1) at path coordinate s_m with
    path velocity v_mps. Arrived: on `target` with dwell_left_s of its dwell still to hold.
    """

    target: int
    s_m: float = 0.0
    v_mps: float = 0.0
    arrived: bool = True
    dwell_left_s: float = 0.0

    def done(self, route: Route) -> bool:
        """Return True when the last target is reached and its dwell is over."""
        return self.arrived and self.target == route.last and self.dwell_left_s <= 0.0


class PieceKind(enum.IntEnum):
    """What ref does during one piece of a plan."""

    MOVE = 0     # constant path acceleration along a move
    DWELL = 1    # holding on a target (counts as its dwell)
    REST = 2     # holding mid-move after a stop (the stopping tail)
    DONE = 3     # on the last target, dwell over: holds forever


# Columns of the piece table of a PiecewiseReference: the piece, then the coefficients of
# position = C0 + tau (C1 + tau C2), velocity = C1 + tau CA, acceleration = CA (x, y each).
_T0, _KIND, _TARGET, _S0, _V0, _ACC, _DWELL, _OX, _OY, _UX, _UY = range(11)
_C0, _C1, _C2, _CA = slice(11, 13), slice(13, 15), slice(15, 17), slice(17, 19)


def _piece(t0: float, kind: PieceKind, target: int, s0: float, v0: float, acc: float,
           dwell: float, origin: np.ndarray, u: np.ndarray) -> list[float]:
    ox, oy, ux, uy = float(origin[0]), float(origin[1]), float(u[0]), float(u[1])
    half = 0.5 * acc
    return [t0, float(kind), float(target), s0, v0, acc, dwell, ox, oy, ux, uy,
            ox + ux * s0, oy + uy * s0, ux * v0, uy * v0, ux * half, uy * half,
            ux * acc, uy * acc]


class PiecewiseReference:
    """
    ref as pieces of constant path acceleration; time 0 is the plan's origin.

    Piece p covers [t0(p), t0(p+1)); the last one lasts forever. Along the move's segment,
    position = origin + u (s0 + v0 tau + acc tau^2 / 2), tau = t - t0, evaluated as
    C0 + tau (C1 + tau C2); a hold has C1 = C2 = 0 and so returns the same exact point at
    every sample (what the feasibility check and the fallback rely on).
    """

    def __init__(self, rows: list[list[float]], route: Route):
        self.route = route
        self.table = np.array(rows, dtype=float)
        self.t0 = np.ascontiguousarray(self.table[:, _T0])
        self._t0_list = [r[_T0] for r in rows]
        self._c0 = np.ascontiguousarray(self.table[:, _C0])
        self._c1 = np.ascontiguousarray(self.table[:, _C1])
        self._c2 = np.ascontiguousarray(self.table[:, _C2])
        self._ca = np.ascontiguousarray(self.table[:, _CA])

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ref position [m], velocity [m/s], acceleration [m/s^2] (n, 2) at t_s (n,)."""
        block = self.sample_block(t_s)
        return block[:, 0:2], block[:, 2:4], block[:, 4:6]

    def sample_block(self, t_s: np.ndarray) -> np.ndarray:
        """
        Return (n, 6): position x, y [m], velocity x, y [m/s], acceleration x, y [m/s^2].

        t_s must be sorted. Each sample is computed from its own piece only, with the same
        arithmetic whatever the other samples, so a tick sampled twice gives the same bits.
        """
        first = bisect.bisect_right(self._t0_list, t_s[0]) - 1
        if first == bisect.bisect_right(self._t0_list, t_s[-1]) - 1:   # t_s sorted: one piece
            first = max(first, 0)
            c0, c1, c2, ca = self._c0[first], self._c1[first], self._c2[first], self._ca[first]
            tau = (t_s - self._t0_list[first])[:, None]
        else:
            p = np.searchsorted(self.t0, t_s, side='right') - 1
            np.maximum(p, 0, out=p)
            c0, c1, c2, ca = self._c0[p], self._c1[p], self._c2[p], self._ca[p]
            tau = (t_s - self.t0[p])[:, None]
        out = np.empty((t_s.shape[0], 6))
        out[:, 0:2] = c0 + tau * (c1 + tau * c2)
        out[:, 2:4] = c1 + tau * ca
        out[:, 4:6] = ca
        return out

    def hold_start_s(self) -> float:
        """Return when the last piece (a hold) starts [s]."""
        return float(self.t0[-1])

    def cursor_at(self, t_s: float) -> RefCursor:
        """Return the route cursor at time t_s (the state a new plan would start from)."""
        p = int(np.searchsorted(self.t0, t_s, side='right')) - 1
        row = self.table[p]
        tau = t_s - row[_T0]
        kind = int(row[_KIND])
        target = int(row[_TARGET])
        if kind == PieceKind.MOVE:
            acc = row[_ACC]
            return RefCursor(target, float(row[_S0] + tau * (row[_V0] + 0.5 * acc * tau)),
                             float(row[_V0] + acc * tau), False,
                             float(self.route.dwell_s[target]))
        if kind == PieceKind.REST:
            return RefCursor(target, float(row[_S0]), 0.0, False,
                             float(self.route.dwell_s[target]))
        return RefCursor(target, 0.0, 0.0, True, max(0.0, float(row[_DWELL] - tau)))

    def hold_position(self) -> np.ndarray:
        """Return the position of the last piece, which must be a hold (2,)."""
        row = self.table[-1]
        if int(row[_KIND]) == PieceKind.MOVE:
            raise ValueError('the last piece is a move')
        return row[_C0].copy()


def _hold_row(t0: float, kind: PieceKind, target: int, point: np.ndarray,
              dwell_left: float = 0.0) -> list[float]:
    return _piece(t0, kind, target, 0.0, 0.0, 0.0, dwell_left, point, np.zeros(2))


def plan_reference(cursor: RefCursor, route: Route, scale: float, duration_s: float,
                   shed_at_full: bool = False, tick_s: float = 0.0,
                   accel_scale: float | None = None) -> tuple[
                       PiecewiseReference, RefCursor, list[tuple[float, int]]]:
    """
    Plan ref from cursor at speed scale `scale` over at least [0, duration_s].

    Every move uses v_lim = scale v_path and a_acc = scale a_path and may brake up to the
    full a_path (what the state needs to stop on its target); each target is held for its
    dwell; the last target is held forever. A start above the scaled speed limit slows to it
    at the scaled deceleration, or at the full a_path if shed_at_full. Return the plan, the
    cursor at duration_s and the arrivals (time [s], target index) at or before duration_s.
    duration_s may be math.inf (the whole route). tick_s > 0 (the plan's origin being a tick):
    each move's deceleration and arrival fall on ticks (_tick_aligned_phases) and dwells are
    held to the next tick, so that departures stay on ticks too. accel_scale (default: scale)
    sets a_acc = accel_scale a_path apart from the speed limit.
    """
    if not 0.0 < scale <= 1.0:
        raise ValueError(f'scale must be in (0, 1], got {scale}')
    a_scale = scale if accel_scale is None else accel_scale
    if not 0.0 < a_scale <= 1.0:
        raise ValueError(f'accel_scale must be in (0, 1], got {accel_scale}')
    rows: list[list[float]] = []
    arrivals: list[tuple[float, int]] = []
    t = 0.0
    c = cursor
    targets = route.targets_m
    while True:
        j = c.target
        if c.arrived:
            if c.dwell_left_s > 0.0:
                rows.append(_hold_row(t, PieceKind.DWELL, j, targets[j], c.dwell_left_s))
                t += c.dwell_left_s
                if t > duration_s:
                    break
            if j == route.last:
                rows.append(_hold_row(t, PieceKind.DONE, j, targets[j]))
                break
            c = RefCursor(j + 1, 0.0, 0.0, False, float(route.dwell_s[j + 1]))
            continue
        vp, ap = route.v_path_mps[j], route.a_path_mps2[j]
        phases = move_phases(c.s_m, c.v_mps, route.distance_m[j], scale * vp, a_scale * ap, ap,
                             ap if shed_at_full else 0.0) if route.distance_m[j] > 0.0 else []
        if tick_s > 0.0:
            phases = _tick_aligned_phases(c.s_m, c.v_mps, route.distance_m[j], scale * vp,
                                          a_scale * ap, ap, t, tick_s, phases)
        s, v = c.s_m, c.v_mps
        o, u = targets[j - 1], route.direction[j]
        for dur, acc in phases:
            rows.append(_piece(t, PieceKind.MOVE, j, s, v, acc, 0.0, o, u))
            s += dur * (v + 0.5 * acc * dur)
            v += acc * dur
            t += dur
        dwell = float(route.dwell_s[j])
        if tick_s > 0.0 and dwell > 0.0:     # held to the next tick: departures stay on ticks
            dwell = math.ceil(dwell / tick_s - 1e-9) * tick_s
        if t > duration_s:
            rows.append(_hold_row(t, PieceKind.DWELL, j, targets[j], dwell))
            break
        arrivals.append((t, j))
        c = RefCursor(j, 0.0, 0.0, True, dwell)
    plan = PiecewiseReference(rows, route)
    end = plan.cursor_at(duration_s) if math.isfinite(duration_s) else c
    return plan, end, arrivals


def stopping_plan(cursor: RefCursor, route: Route,
                  brake_time_s: float = 0.0) -> PiecewiseReference:
    """
    Return a stopping tail from cursor: brake to rest, then hold.

    brake_time_s = 0: brake at the full path limit a_path (the hard tail). Otherwise brake at
    |v| / brake_time_s (the soft tail), but at least what stops on the target and at most
    a_path. A moving ref stops on its segment, never past its target (every committed state
    can stop before its target at a_path); a ref on a target holds there (the time held counts
    towards its dwell).
    """
    j = cursor.target
    targets = route.targets_m
    if cursor.arrived:
        kind = PieceKind.DONE if (j == route.last and cursor.dwell_left_s <= 0.0) \
            else PieceKind.DWELL
        return PiecewiseReference([_hold_row(0.0, kind, j, targets[j], cursor.dwell_left_s)],
                                  route)
    o, u = targets[j - 1], route.direction[j]
    rows: list[list[float]] = []
    s, v = cursor.s_m, cursor.v_mps
    t = 0.0
    if v != 0.0:
        a = route.a_path_mps2[j]
        if brake_time_s > 0.0 and v > 0.0:
            rem = route.distance_m[j] - s
            need = v * v / (2.0 * rem) if rem > 0.0 else a
            a = min(a, max(v / brake_time_s, need))
        t = abs(v) / a
        acc = -math.copysign(a, v)
        rows.append(_piece(0.0, PieceKind.MOVE, j, s, v, acc, 0.0, o, u))
        s = min(route.distance_m[j], s + v * abs(v) / (2.0 * a))
    rows.append(_piece(t, PieceKind.REST, j, s, 0.0, 0.0, 0.0, o, u))
    return PiecewiseReference(rows, route)


def continued_stopping_plan(plan: PiecewiseReference, arrivals: Sequence[tuple[float, int]],
                            route: Route, t_from_s: float, horizon_s: float,
                            brake_time_s: float = 0.0) -> PiecewiseReference:
    """
    Return plan from t_from_s on (time 0 there), followed for horizon_s, then a stopping tail.

    The look-ahead tail of dualstage_governor.speed_plan: ref keeps to the candidate's own plan
    (its arrivals: plan_reference's, time [s] and target) for horizon_s [s] and then stops as
    stopping_plan(cursor, route, brake_time_s) does. At the first arrival after t_from_s it
    stops early, resting on the target (a REST piece at the end of the move, as a stopping
    tail that brakes onto its target does), so a tail never reaches a target: following it as
    the fallback never skips an arrival, which the next plan from there reports. The pieces
    up to the cut are the plan's own, time-shifted (equal up to the rounding of the shift);
    with horizon_s = 0 this is stopping_plan from plan.cursor_at(t_from_s).
    """
    if horizon_s < 0.0:
        raise ValueError(f'horizon_s must be >= 0, got {horizon_s}')
    t_cut = t_from_s + horizon_s
    arrival = next(((t, j) for t, j in arrivals if t_from_s < t <= t_cut), None)
    if arrival is not None:
        t_cut = arrival[0]
    rows = [r for r in plan.table.tolist() if r[_T0] < t_cut]
    first = max((i for i, r in enumerate(rows) if r[_T0] <= t_from_s), default=0)
    rows = rows[first:]
    for r in rows:
        r[_T0] -= t_from_s
    if arrival is not None:
        j = arrival[1]
        rows.append(_piece(t_cut - t_from_s, PieceKind.REST, j, float(route.distance_m[j]),
                           0.0, 0.0, 0.0, route.targets_m[j - 1], route.direction[j]))
        return PiecewiseReference(rows, route)
    stop = stopping_plan(plan.cursor_at(t_cut), route, brake_time_s).table.tolist()
    for r in stop:
        r[_T0] += t_cut - t_from_s
    if horizon_s == 0.0:
        rows = []
    return PiecewiseReference(rows + stop, route)


def nominal_reference(route: Route, start_hold_s: float = 0.0) -> tuple[
        PiecewiseReference, list[tuple[float, int]]]:
    """
    Return the full-speed ref of the whole route (the paper's unslowed reference).

    ref rests on the first target for max(its dwell, start_hold_s), then visits every target.
    """
    start = RefCursor(0, 0.0, 0.0, True, max(float(route.dwell_s[0]), start_hold_s))
    plan, _, arrivals = plan_reference(start, route, 1.0, math.inf)
    return plan, [(0.0, 0)] + arrivals
