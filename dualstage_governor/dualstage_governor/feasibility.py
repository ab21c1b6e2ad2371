"""
Feasibility of a new coarse step: reachability (Prop. 1, eq. 11-16) and eq. 19 (chord form).

Terminal box of step m (eq. 14): |x - x_bar(m)| <= (delta_pos, delta_vel). Step m is
feasible when (a) every vertex v of box(m-1) has an admissible torque u, |u| <= u_max, with
A v + B u in box(m) (Prop. 1; for each vertex the admissible u form the intersection of two
1-D intervals, one per row of A v + B u, with [-u_max, u_max]), (b) box(m) lies inside the
coarse stroke and speed limits (5a), and (c) eq. 19 in its chord form (issue 13.1,
docs/internals.md): with ref(m) the ref sample at the instant m Ts and w(m) the largest
deviation of ref from its own chord over period m (chord_deviation_m),
|ref(m-1) - ys_bar(m-1)| + delta_pos + w(m) <= d and |ref(m) - ys_bar(m)| + delta_pos + w(m)
<= d, with d the tightened stroke bound.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import functools

import numpy as np

from dualstage_common.params import ParamError
from dualstage_common.plant_config import PlantConfig
from dualstage_common.coarse_model import discretize

ROUNDING_REL = 1e-12   # [-] of a limit: floating-point allowance of the box-in-limits rows

# Vertex offsets (sign of delta_pos, sign of delta_vel) of a terminal box.
VERTEX_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])


class Violation(enum.IntEnum):
    """Which condition a step fails."""

    REACH = 0        # Prop. 1: a vertex of box(m-1) cannot be driven into box(m)
    STROKE = 1       # box(m) leaves the coarse stroke (5a)
    SPEED = 2        # box(m) leaves the coarse speed limit (5a)
    REF_START = 3    # eq. 19 (chord form) at the start of period m: ref(m-1), ys_bar(m-1)
    REF_END = 4      # eq. 19 (chord form) at the end of period m: ref(m), ys_bar(m)


@dataclass(frozen=True, eq=False)
class AxisFeasibilityModel:
    """
    One axis: x(k+1) = A x(k) + B u(k) at Ts (eq. 4a), limits (5) and the governor's boxes.

    stroke_bound_m is d of eq. 19: d_max,f minus the inter-sample margins
    (PlantConfig.stroke_bound_m: a_bound,s Ts^2 / 8 of the coarse stage and a_max,f Tf^2 / 8
    of the fine stage).
    """

    a: np.ndarray             # (2, 2)
    b: np.ndarray             # (2,)
    u_max_nm: float
    stroke_m: float           # d_max,s
    v_max_mps: float          # v_max,s
    delta_pos_m: float
    delta_vel_mps: float
    stroke_bound_m: float     # d of eq. 19

    @classmethod
    def from_plant(cls, plant: PlantConfig, axis: str, delta_pos_m: float,
                   delta_vel_mps: float) -> 'AxisFeasibilityModel':
        """Build for axis 'x' or 'y' with the exact ZOH model at Ts."""
        i = plant.axis_index(axis)
        c = plant.coarse[i]
        a, b = discretize(c, plant.timing.ts_s)
        d = plant.stroke_bound_m(axis)
        return cls(a, b, c.u_max_nm, c.stroke_m, c.v_max_mps, delta_pos_m, delta_vel_mps, d)

    def vertices(self, x: np.ndarray, delta_vel_mps: float | None = None) -> np.ndarray:
        """
        Return the 4 corners (4, 2) of the terminal box around x = (pos [m], vel [m/s]).

        delta_vel_mps: the box's velocity half-width (None: the model's delta_vel).
        """
        dv = self.delta_vel_mps if delta_vel_mps is None else delta_vel_mps
        return np.asarray(x, dtype=float) + VERTEX_SIGNS * (self.delta_pos_m, dv)


def vertex_input_intervals(model: AxisFeasibilityModel, x_prev: np.ndarray,
                           x_next: np.ndarray, dv_prev_mps: float | None = None,
                           dv_next_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (lo, hi) (4,): per vertex v of box(x_prev), the torques u with A v + B u in box(x_next).

    Each row r of A v + B u gives lo_r <= B_r u <= hi_r, a 1-D interval in u (a row with
    B_r = 0 gives all or nothing); intersected with [-u_max, u_max]. The vertex can be driven
    into box(x_next) iff lo <= hi (Prop. 1, condition 29 of the appendix). dv_prev_mps,
    dv_next_mps: the velocity half-widths of the two boxes (None: the model's delta_vel).
    """
    dv_next = model.delta_vel_mps if dv_next_mps is None else dv_next_mps
    half = np.array([model.delta_pos_m, dv_next])
    x_next = np.asarray(x_next, dtype=float)
    lo = np.full(4, -model.u_max_nm)
    hi = np.full(4, model.u_max_nm)
    for i, v in enumerate(model.vertices(x_prev, dv_prev_mps)):
        free = model.a @ v
        for r in range(2):
            row_lo = x_next[r] - half[r] - free[r]
            row_hi = x_next[r] + half[r] - free[r]
            br = model.b[r]
            if br > 0.0:
                lo[i], hi[i] = max(lo[i], row_lo / br), min(hi[i], row_hi / br)
            elif br < 0.0:
                lo[i], hi[i] = max(lo[i], row_hi / br), min(hi[i], row_lo / br)
            elif not row_lo <= 0.0 <= row_hi:
                lo[i], hi[i] = 1.0, -1.0
    return lo, hi


def reachable(model: AxisFeasibilityModel, x_prev: np.ndarray, x_next: np.ndarray,
              dv_prev_mps: float | None = None, dv_next_mps: float | None = None) -> bool:
    """Return True if box(x_prev) can be driven into box(x_next) in one step (Prop. 1)."""
    lo, hi = vertex_input_intervals(model, x_prev, x_next, dv_prev_mps, dv_next_mps)
    return bool(np.all(lo <= hi))


def stroke_room_m(model: AxisFeasibilityModel) -> float:
    """
    Return the largest |x_bar position| [m] whose terminal box lies inside the stroke (5a).

    d_max,s - delta_pos, the governor's reach (pattern_reach_m), plus ROUNDING_REL d_max,s:
    ys_bar at rest on a target is the FIR (eq. 10) of a constant, exact only to a few ulps
    (2.8e-17 m above 0.247 m seen), so a target on the reach boundary must not fail its own
    check by rounding. The allowance (0.25 pm at 0.25 m) is no physical length; the coarse
    plant's own stroke ratio is measured on its trajectory.
    """
    return model.stroke_m - model.delta_pos_m + ROUNDING_REL * model.stroke_m


def speed_room_mps(model: AxisFeasibilityModel, delta_vel_mps: float | None = None) -> float:
    """Return the largest |x_bar velocity| [m/s] whose box lies inside v_max,s (5b)."""
    dv = model.delta_vel_mps if delta_vel_mps is None else delta_vel_mps
    return model.v_max_mps - dv + ROUNDING_REL * model.v_max_mps


def box_within_limits(model: AxisFeasibilityModel, x: np.ndarray,
                      delta_vel_mps: float | None = None) -> bool:
    """Return True if the terminal box around x lies inside the coarse limits (5a)."""
    return bool(abs(x[0]) <= stroke_room_m(model)
                and abs(x[1]) <= speed_room_mps(model, delta_vel_mps))


@functools.lru_cache(maxsize=8)
def _tick_fractions(nf: int) -> np.ndarray:
    """Return i / nf, i = 0..nf-1 (read-only: shared by every call)."""
    frac = np.arange(nf) / nf
    frac.flags.writeable = False
    return frac


def chord_deviation_m(samples_m: np.ndarray, ends_m: np.ndarray) -> np.ndarray:
    """
    Return w [m] per period: the largest |ref - chord| over the fine samples of the period.

    samples_m (..., P, Nf): the samples of P consecutive periods, each from its first tick
    (the previous period's end) on; ends_m (..., P): each period's last sample (its step
    instant). The chord of a period joins its first and last sample; the last sample is on it.
    """
    samples_m = np.asarray(samples_m, dtype=float)
    ends_m = np.asarray(ends_m, dtype=float)
    start = samples_m[..., :1]
    chord = start + (ends_m[..., None] - start) * _tick_fractions(samples_m.shape[-1])
    return np.abs(samples_m - chord).max(axis=-1)


def chord_margins(ref_prev_m: float, ref_next_m: float, ys_prev_m: float, ys_next_m: float,
                  chord_dev_m: float, delta_pos_m: float, bound_m: float) -> np.ndarray:
    """
    Return the 2 margins [m] of eq. 19 in chord form for one period; feasible iff both >= 0.

    Order: at the period's start (ref(m-1), ys_bar(m-1)), at its end (ref(m), ys_bar(m)):
    bound - (|ref - ys_bar| + delta_pos + w(m)).
    """
    return np.array([bound_m - (abs(r - ys) + delta_pos_m + chord_dev_m)
                     for r, ys in ((ref_prev_m, ys_prev_m), (ref_next_m, ys_next_m))])


# Columns of a step row: box centre, the ref bounds of the period that ends at the step
# (eq. 18: published, not checked), ref at the step instant, the period's chord deviation w.
ROW_POS, ROW_VEL, ROW_REF_MAX, ROW_REF_MIN = slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 8)
ROW_REF, ROW_CHORD_DEV, ROW_DELTA_VEL = slice(8, 10), slice(10, 12), slice(12, 14)
ROW_WIDTH = 14


class ChainChecker:
    """
    Vectorised test of a chain of steps for both axes at once.

    A chain is given as rows (n+1, 14), one per step m0..m0+n: position x, y [m], velocity
    x, y [m/s] of x_bar(m), ref_max x, y and ref_min x, y of period m [m] (not checked), ref
    x, y at the instant m Ts [m], the chord deviation w x, y of period m [m] (unused in the
    first row) and the velocity half-width delta_vel x, y of box(m) [m/s]. Every condition is
    a linear function of two consecutive rows kept inside an interval (or one-sided), so the
    whole chain is two small matrix products and two comparisons.

    Prop. 1 is reduced, exactly, from four vertex intervals to six one-sided rows per step and
    axis on r = x_bar(m) - A x_bar(m-1): with rp = r_pos / B_pos and rv = r_vel / B_vel, every
    vertex interval (a position-row interval, a velocity-row interval and [-u_max, u_max]) is
    non-empty iff each lower end is below each upper end, i.e. iff rp, rv and rp - rv, each
    shifted by multiples of delta_vel(m-1) and delta_vel(m), lie below and above constants
    fixed by A, B, u_max and delta_pos. The box's delta_vel is a column of the rows (per-step
    sizing, issue 13.2), so a chain whose boxes change size is checked exactly too.
    """

    def __init__(self, models: tuple[AxisFeasibilityModel, AxisFeasibilityModel]):
        self.models = models
        w_prev, w_next, lo, hi, meaning = [], [], [], [], []

        def feature(prev: dict, nxt: dict, lb: float, ub: float, what: Violation,
                    axis: int) -> None:
            cp, cn = np.zeros(ROW_WIDTH), np.zeros(ROW_WIDTH)
            for col, w in prev.items():
                cp[col] = w
            for col, w in nxt.items():
                cn[col] = w
            w_prev.append(cp)
            w_next.append(cn)
            lo.append(lb)
            hi.append(ub)
            meaning.append((axis, what))

        for ax, m in enumerate(models):
            if not (m.b[0] > 0.0 and m.b[1] > 0.0):
                raise ParamError('the coarse model must have B > 0 in both rows (L > 0)')
            a, b = m.a, m.b
            p, v = ax, 2 + ax                                  # columns of this axis
            dv = 12 + ax                        # delta_vel of the box: prev row box(m-1)
            dp, u_max = m.delta_pos_m, m.u_max_nm
            rp_prev = {p: -a[0, 0] / b[0], v: -a[0, 1] / b[0]}
            rv_prev = {p: -a[1, 0] / b[1], v: -a[1, 1] / b[1]}
            # Over the vertices (+-dp, +-dv(m-1)) of box(m-1), A o has extremes
            # +-(|a00| dp + |a01| dv(m-1)) and +-(|a10| dp + |a11| dv(m-1)); box(m) has half
            # widths (dp, dv(m)). With the per-vertex torque bounds u >= rp - (c0 + dp) / b0,
            # u <= rp - (c0 - dp) / b0 (position row), the same with (c1, dv(m), b1)
            # (velocity row) and |u| <= u_max, each vertex has a torque iff every lower end
            # is below every upper end: six one-sided rows, linear in the rows (exact).
            k01, k11 = abs(a[0, 1]) / b[0], abs(a[1, 1]) / b[1]
            feature({**rp_prev, dv: k01}, {p: 1.0 / b[0]}, -np.inf,
                    dp * (1.0 - abs(a[0, 0])) / b[0] + u_max, Violation.REACH, ax)
            feature({**rp_prev, dv: -k01}, {p: 1.0 / b[0]},
                    dp * (abs(a[0, 0]) - 1.0) / b[0] - u_max, np.inf, Violation.REACH, ax)
            feature({**rv_prev, dv: k11}, {v: 1.0 / b[1], dv: -1.0 / b[1]}, -np.inf,
                    -abs(a[1, 0]) * dp / b[1] + u_max, Violation.REACH, ax)
            feature({**rv_prev, dv: -k11}, {v: 1.0 / b[1], dv: 1.0 / b[1]},
                    abs(a[1, 0]) * dp / b[1] - u_max, np.inf, Violation.REACH, ax)
            alpha = abs(a[0, 0] / b[0] - a[1, 0] / b[1])
            beta = abs(a[0, 1] / b[0] - a[1, 1] / b[1])
            diff = {p: rp_prev[p] - rv_prev[p], v: rp_prev[v] - rv_prev[v]}
            feature({**diff, dv: beta}, {p: 1.0 / b[0], v: -1.0 / b[1], dv: -1.0 / b[1]},
                    -np.inf, dp / b[0] - alpha * dp, Violation.REACH, ax)
            feature({**diff, dv: -beta}, {p: 1.0 / b[0], v: -1.0 / b[1], dv: 1.0 / b[1]},
                    alpha * dp - dp / b[0], np.inf, Violation.REACH, ax)
            room = stroke_room_m(m)
            feature({}, {p: 1.0}, -room, room, Violation.STROKE, ax)
            # (5b): |v_bar(m)| + dv(m) <= v_max,s (with the rounding allowance)
            room = m.v_max_mps + ROUNDING_REL * m.v_max_mps
            feature({}, {v: 1.0, dv: 1.0}, -np.inf, room, Violation.SPEED, ax)
            feature({}, {v: 1.0, dv: -1.0}, -room, np.inf, Violation.SPEED, ax)
            # eq. 19, chord form: |ref(j) - ys_bar(j)| + delta_pos + w(m) <= d at both ends
            # j = m-1, m of period m, i.e. ref(j) - ys_bar(j) + w(m) <= d - delta_pos and
            # ref(j) - ys_bar(j) - w(m) >= -(d - delta_pos).
            room = m.stroke_bound_m - m.delta_pos_m
            r, w = 8 + ax, 10 + ax
            for s in (1.0, -1.0):
                lb, ub = (-np.inf, room) if s > 0 else (-room, np.inf)
                feature({r: 1.0, p: -1.0}, {w: s}, lb, ub, Violation.REF_START, ax)
                feature({}, {r: 1.0, p: -1.0, w: s}, lb, ub, Violation.REF_END, ax)
        self.w_prev = np.array(w_prev).T                      # (ROW_WIDTH, features)
        self.w_next = np.array(w_next).T
        self.lo = np.array(lo)
        self.hi = np.array(hi)
        self.meaning = meaning                                # (axis, Violation) per feature

    def features(self, rows: np.ndarray) -> np.ndarray:
        """Return the (n, features) values of every condition for steps m0+1..m0+n."""
        return rows[:-1] @ self.w_prev + rows[1:] @ self.w_next

    def first_violation(self, rows: np.ndarray) -> tuple[int, int, Violation] | None:
        """Return (step offset 1..n, axis, Violation) of the first failure, or None."""
        f = self.features(rows)
        return self._first_of((f < self.lo) | (f > self.hi))

    def first_violations(self, chains: np.ndarray) -> list[tuple[int, int, Violation] | None]:
        """Return first_violation of each chain of chains (k, n+1, 14), in one product."""
        f = chains[:, :-1] @ self.w_prev + chains[:, 1:] @ self.w_next
        return [self._first_of(b) for b in (f < self.lo) | (f > self.hi)]

    def _first_of(self, bad: np.ndarray) -> tuple[int, int, Violation] | None:
        """Return (step offset, axis, Violation) of the first True of bad (n, features)."""
        first = int(bad.argmax())                    # first True in step order, or 0
        if not bad.flat[first]:
            return None
        i, j = divmod(first, bad.shape[1])
        axis, what = self.meaning[j]
        return i + 1, axis, what

    def feasible(self, rows: np.ndarray) -> bool:
        """Return True if every step of the chain passes every check."""
        return self.first_violation(rows) is None
