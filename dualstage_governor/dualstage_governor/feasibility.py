"""
Feasibility of a new coarse step: reachability (Prop. 1, eq. 11-16) and eq. 18-19.

Terminal box of step m (eq. 14): |x - x_bar(m)| <= (delta_pos, delta_vel). Step m is
feasible when (a) every vertex v of box(m-1) has an admissible torque u, |u| <= u_max, with
A v + B u in box(m) (Prop. 1; for each vertex the admissible u form the intersection of two
1-D intervals, one per row of A v + B u, with [-u_max, u_max]), (b) box(m) lies inside the
coarse stroke and speed limits (5a), and (c) the ref bounds of period m stay within the
tightened stroke d of ys_bar(m-1) and ys_bar(m), each shifted by +-delta_pos (eq. 19).
"""

from __future__ import annotations

from dataclasses import dataclass
import enum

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
    REF_MAX = 3      # eq. 19 with ref_max(m)
    REF_MIN = 4      # eq. 19 with ref_min(m)


@dataclass(frozen=True, eq=False)
class AxisFeasibilityModel:
    """
    One axis: x(k+1) = A x(k) + B u(k) at Ts (eq. 4a), limits (5) and the governor's boxes.

    stroke_bound_m is d of eq. 19: d_max,f minus the inter-sample margin a_bound Ts^2 / 8.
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
        d = plant.fine[i].stroke_m - plant.intersample_margin_m(axis)
        return cls(a, b, c.u_max_nm, c.stroke_m, c.v_max_mps, delta_pos_m, delta_vel_mps, d)

    def vertices(self, x: np.ndarray) -> np.ndarray:
        """Return the 4 corners (4, 2) of the terminal box around x = (pos [m], vel [m/s])."""
        return np.asarray(x, dtype=float) + VERTEX_SIGNS * (self.delta_pos_m, self.delta_vel_mps)


def vertex_input_intervals(model: AxisFeasibilityModel, x_prev: np.ndarray,
                           x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (lo, hi) (4,): per vertex v of box(x_prev), the torques u with A v + B u in box(x_next).

    Each row r of A v + B u gives lo_r <= B_r u <= hi_r, a 1-D interval in u (a row with
    B_r = 0 gives all or nothing); intersected with [-u_max, u_max]. The vertex can be driven
    into box(x_next) iff lo <= hi (Prop. 1, condition 29 of the appendix).
    """
    half = np.array([model.delta_pos_m, model.delta_vel_mps])
    x_next = np.asarray(x_next, dtype=float)
    lo = np.full(4, -model.u_max_nm)
    hi = np.full(4, model.u_max_nm)
    for i, v in enumerate(model.vertices(x_prev)):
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


def reachable(model: AxisFeasibilityModel, x_prev: np.ndarray, x_next: np.ndarray) -> bool:
    """Return True if box(x_prev) can be driven into box(x_next) in one step (Prop. 1)."""
    lo, hi = vertex_input_intervals(model, x_prev, x_next)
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


def speed_room_mps(model: AxisFeasibilityModel) -> float:
    """Return the largest |x_bar velocity| [m/s] whose box lies inside v_max,s (5b)."""
    return model.v_max_mps - model.delta_vel_mps + ROUNDING_REL * model.v_max_mps


def box_within_limits(model: AxisFeasibilityModel, x: np.ndarray) -> bool:
    """Return True if the terminal box around x lies inside the coarse limits (5a)."""
    return bool(abs(x[0]) <= stroke_room_m(model) and abs(x[1]) <= speed_room_mps(model))


def intersample_margins(ref_max_m: float, ref_min_m: float, ys_prev_m: float,
                        ys_next_m: float, delta_pos_m: float, bound_m: float) -> np.ndarray:
    """
    Return the 8 margins [m] of eq. 19 with the +-delta_pos tightening; feasible iff all >= 0.

    Order: for ys in (ys_bar(m-1), ys_bar(m)), for R in (ref_max, ref_min), for s in (+1, -1):
    bound - |R - (ys + s delta_pos)|.
    """
    out = []
    for ys in (ys_prev_m, ys_next_m):
        for r in (ref_max_m, ref_min_m):
            for s in (1.0, -1.0):
                out.append(bound_m - abs(r - (ys + s * delta_pos_m)))
    return np.array(out)


# Columns of a step row: box centre and the ref bounds of the period that ends at the step.
ROW_POS, ROW_VEL, ROW_REF_MAX, ROW_REF_MIN = slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 8)
ROW_WIDTH = 8


class ChainChecker:
    """
    Vectorised test of a chain of steps for both axes at once.

    A chain is given as rows (n+1, 8), one per step m0..m0+n: position x, y [m], velocity
    x, y [m/s] of x_bar(m), then ref_max x, y and ref_min x, y of period m [m] (unused in the
    first row). Every condition is a linear function of two consecutive rows kept inside an
    interval, so the whole chain is two small matrix products and two comparisons.

    Prop. 1 is reduced, exactly, from four vertex intervals to three intervals per step and
    axis on r = x_bar(m) - A x_bar(m-1): with rp = r_pos / B_pos and rv = r_vel / B_vel, every
    vertex interval (a position-row interval, a velocity-row interval and [-u_max, u_max]) is
    non-empty iff each lower end is below each upper end, i.e. iff rp, rv and rp - rv lie in
    intervals fixed by A, B, u_max and the box.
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
            off = VERTEX_SIGNS * (m.delta_pos_m, m.delta_vel_mps)
            c = off @ a.T                                      # A o for each vertex o
            p_lo = (c[:, 0] + m.delta_pos_m) / b[0]            # u >= rp - p_lo (position row)
            p_hi = (c[:, 0] - m.delta_pos_m) / b[0]            # u <= rp - p_hi
            v_lo = (c[:, 1] + m.delta_vel_mps) / b[1]
            v_hi = (c[:, 1] - m.delta_vel_mps) / b[1]
            rp_prev = {p: -a[0, 0] / b[0], v: -a[0, 1] / b[0]}
            rv_prev = {p: -a[1, 0] / b[1], v: -a[1, 1] / b[1]}
            feature(rp_prev, {p: 1.0 / b[0]}, np.max(p_hi) - m.u_max_nm,
                    np.min(p_lo) + m.u_max_nm, Violation.REACH, ax)
            feature(rv_prev, {v: 1.0 / b[1]}, np.max(v_hi) - m.u_max_nm,
                    np.min(v_lo) + m.u_max_nm, Violation.REACH, ax)
            feature({p: rp_prev[p] - rv_prev[p], v: rp_prev[v] - rv_prev[v]},
                    {p: 1.0 / b[0], v: -1.0 / b[1]}, np.max(p_hi - v_lo), np.min(p_lo - v_hi),
                    Violation.REACH, ax)
            room = stroke_room_m(m)
            feature({}, {p: 1.0}, -room, room, Violation.STROKE, ax)
            room = speed_room_mps(m)
            feature({}, {v: 1.0}, -room, room, Violation.SPEED, ax)
            # eq. 19 with +-delta_pos: |R - ys| + delta_pos <= d for R in {ref_max(m),
            # ref_min(m)} and ys in {ys_bar(m-1), ys_bar(m)}.
            room = m.stroke_bound_m - m.delta_pos_m
            for col, what in ((4 + ax, Violation.REF_MAX), (6 + ax, Violation.REF_MIN)):
                feature({p: -1.0}, {col: 1.0}, -room, room, what, ax)
                feature({}, {col: 1.0, p: -1.0}, -room, room, what, ax)
        self.w_prev = np.array(w_prev).T                      # (8, features)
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
        bad = (f < self.lo) | (f > self.hi)
        first = int(bad.argmax())                    # first True in step order, or 0
        if not bad.flat[first]:
            return None
        i, j = divmod(first, bad.shape[1])
        axis, what = self.meaning[j]
        return i + 1, axis, what

    def feasible(self, rows: np.ndarray) -> bool:
        """Return True if every step of the chain passes every check."""
        return self.first_violation(rows) is None
