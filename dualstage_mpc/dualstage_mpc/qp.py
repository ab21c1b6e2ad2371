"""
QP (25) of the coarse MPC with cost (21), in condensed (eq. 26) and sparse form.

Variables and rows are normalised by the coarse limits (5): u~ = u / u_max,s,
p~ = y_s / d_max,s, v~ = v_s / v_max,s. The decision vector of the condensed form is
U~ = (u~(k), ..., u~(k+N-1)); the sparse form adds the states x~(k+1..k+N).

Rows. Every constraint of (25) bounds one scalar linear function of the plan at one instant:
u_s(k+i) (25d), y_s(k+i) (25e stroke, 25f-25i, 25j position), v_s(k+i) (25e speed, 25j
velocity). Bounds on the same scalar are merged into one interval row lo <= r <= hi by
intersection, which is exact (the feasible set is unchanged, nothing is dropped):

- Chord form (issue 13.1, docs/internals.md, when the horizon carries ref(k+i) and the chord
  deviations w): (25f-25i) at i become |y(k+i) - ref(k+i)| <= d - max(w(k+i), w(k+i+1)),
  i.e. ref(k+i) - room <= y(k+i) <= ref(k+i) + room; a horizon without them (an old
  recording) gets the per-period form below.
- (25f-25i) at i: |y - ref| <= d for ref in {ref_max(k+i), ref_max(k+i+1), ref_min(k+i),
  ref_min(k+i+1)} is y >= ref - d and y <= ref + d for each, i.e.
  max(the four) - d <= y(k+i) <= min(the four) + d. Since ref_min <= ref_max (eq. 18) this is
  max(ref_max(k+i), ref_max(k+i+1)) - d <= y(k+i) <= min(ref_min(k+i), ref_min(k+i+1)) + d;
  the code takes the max/min over all four so that it stays exact for any input.
- (25e) stroke -d_max,s <= y(k+i) <= d_max,s intersects the same interval.
- (25j) at i = N: x_bar_s(k+N) -+ (delta_pos, delta_vel) intersects the position interval and
  the speed interval -v_max,s <= v(k+N) <= v_max,s.

So the 2N + 4N + 8N + 4 one-sided rows of (25) become 3N interval rows (u, y, v at each
step), 6N one-sided rows in the condensed form. The paper's strict "<" of (25f-25i) is
implemented as "<=" (a closed feasible set; the governor's checks (19) use "<=" too). The
horizon's d is the governor's tightened stroke bound (d_max,f minus the inter-sample margin).
An interval with lo > hi makes the QP infeasible by inspection (`QpParameters.has_empty_row`).

Parameter. theta = (x(k), ys_bar(k+1..k+N), pos_lo, pos_hi, vel_lo, vel_hi) with the merged
bounds of each instant (the max/min above is the only non-affine step, done before the QP),
so that the condensed rows are G_p U~ <= S_p theta + W_p (26b) with constant matrices.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np

from dualstage_common.horizon import AxisHorizon
from dualstage_common.plant_config import CoarseAxisConfig
from dualstage_mpc.config import MpcConfig

if TYPE_CHECKING:
    import scipy.sparse as sp


@dataclass(frozen=True)
class QpParameters:
    """
    Per-step data of the QP in physical units: theta of eq. 26 (before normalisation).

    theta = (x0 (2), ys_bar (N), pos_lo (N), pos_hi (N), vel_lo (N), vel_hi (N)); the
    properties are views into it. Index j = i - 1 of each (N,) block is instant k+i, i = 1..N.
    lo, hi (3N,): the same bounds as normalised interval rows (u, then y, then v), in units
    of the row's limit (u_max,s, d_max,s, v_max,s).
    """

    theta: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def n(self) -> int:
        """Return N."""
        return (self.theta.shape[0] - 2) // 5

    def _block(self, j: int) -> np.ndarray:
        n = self.n
        return self.theta[2 + j * n:2 + (j + 1) * n]

    @property
    def x0(self) -> np.ndarray:
        """Return x_s(k): position [m], velocity [m/s], (2,)."""
        return self.theta[:2]

    @property
    def ys_bar_m(self) -> np.ndarray:
        """Return ys_bar(k+i) [m], (N,)."""
        return self._block(0)

    @property
    def pos_lo_m(self) -> np.ndarray:
        """Return the merged lower bound on y_s(k+i) [m], (N,)."""
        return self._block(1)

    @property
    def pos_hi_m(self) -> np.ndarray:
        """Return the merged upper bound on y_s(k+i) [m], (N,)."""
        return self._block(2)

    @property
    def vel_lo_mps(self) -> np.ndarray:
        """Return the merged lower bound on v_s(k+i) [m/s], (N,)."""
        return self._block(3)

    @property
    def vel_hi_mps(self) -> np.ndarray:
        """Return the merged upper bound on v_s(k+i) [m/s], (N,)."""
        return self._block(4)

    def finite(self) -> bool:
        """Return True if every entry is a finite number (a NaN in the inputs propagates)."""
        return bool(np.isfinite(self.theta).all())

    def has_empty_row(self) -> bool:
        """Return True if some merged interval is empty (lo > hi): infeasible by inspection."""
        return bool(np.any(self.lo > self.hi))

    def empty_rows(self) -> np.ndarray:
        """Return the interval rows (indices into lo/hi) that are empty, lo > hi."""
        return np.flatnonzero(self.lo > self.hi)


def merge_bounds(axis: CoarseAxisConfig, horizon: AxisHorizon, x0: np.ndarray) -> QpParameters:
    """
    Merge (25e), (25f-25i) and (25j) into interval bounds on y_s(k+i) and v_s(k+i).

    Return the QpParameters of x0 and horizon; see the module docstring for why the
    intersection is exact. Non-finite inputs give a NaN entry (QpParameters.finite() False).
    """
    n = horizon.horizon_n
    rmax = np.asarray(horizon.ref_max_m, dtype=float)
    rmin = np.asarray(horizon.ref_min_m, dtype=float)
    if rmax.shape != (n + 1,) or rmin.shape != (n + 1,):
        raise ValueError(f'ref_max_m/ref_min_m must have N+1 = {n + 1} values, got '
                         f'{rmax.shape} and {rmin.shape}')
    if np.shape(horizon.terminal) != (2,):
        raise ValueError(f'terminal must have shape (2,), got {np.shape(horizon.terminal)}')
    theta = np.empty(2 + 5 * n)
    theta[:2] = x0
    theta[2:2 + n] = horizon.ys_bar_m
    pos_lo = theta[2 + n:2 + 2 * n]
    pos_hi = theta[2 + 2 * n:2 + 3 * n]
    d = float(horizon.stroke_bound_m)
    if horizon.chord_form:
        # chord form (issue 13.1): |y(k+i) - ref(k+i)| <= d - max(w(k+i), w(k+i+1))
        ref = np.asarray(horizon.ref_pos_m, dtype=float)
        dev = np.asarray(horizon.chord_dev_m, dtype=float)
        if ref.shape != (n,) or dev.shape != (n + 1,):
            raise ValueError(f'ref_pos_m/chord_dev_m must have N = {n} and N+1 values, got '
                             f'{ref.shape} and {dev.shape}')
        room = d - np.maximum(dev[:-1], dev[1:])
        np.subtract(ref, room, out=pos_lo)
        np.add(ref, room, out=pos_hi)
    else:
        # the four bounds of (25f-25i) at instant k+i use periods k+i (index i-1) and k+i+1
        # (i); max/min over all four (not only ref_max/ref_min) keeps the merge exact
        upper = np.maximum(rmax, rmin)
        lower = np.minimum(rmax, rmin)
        np.maximum(upper[:-1], upper[1:], out=pos_lo)
        np.minimum(lower[:-1], lower[1:], out=pos_hi)
        pos_lo -= d
        pos_hi += d
    np.maximum(pos_lo, -axis.stroke_m, out=pos_lo)        # (25e) stroke
    np.minimum(pos_hi, axis.stroke_m, out=pos_hi)
    theta[2 + 3 * n:2 + 4 * n] = -axis.v_max_mps            # (25e) speed
    theta[2 + 4 * n:] = axis.v_max_mps
    # (25j): terminal box around x_bar_s(k+N), at instant k+N (last entry of each block)
    tp, tv = float(horizon.terminal[0]), float(horizon.terminal[1])
    dp, dv = float(horizon.delta_pos_m), float(horizon.delta_vel_mps)
    if all(map(math.isfinite, (tp, tv, dp, dv, d))):
        last = 1 + 2 * n
        theta[last] = max(theta[last], tp - dp)
        theta[last + n] = min(theta[last + n], tp + dp)
        theta[last + 2 * n] = max(theta[last + 2 * n], tv - dv)
        theta[last + 3 * n] = min(theta[last + 3 * n], tv + dv)
    else:
        theta[-1] = math.nan          # max()/min() would hide a NaN
    lo = np.empty(3 * n)
    hi = np.empty(3 * n)
    lo[:n] = -1.0                                         # (25d)
    hi[:n] = 1.0
    inv_p, inv_v = 1.0 / axis.stroke_m, 1.0 / axis.v_max_mps
    np.multiply(pos_lo, inv_p, out=lo[n:2 * n])
    np.multiply(pos_hi, inv_p, out=hi[n:2 * n])
    lo[2 * n:] = -1.0
    hi[2 * n:] = 1.0
    lo[-1] = theta[1 + 4 * n] * inv_v
    hi[-1] = theta[1 + 5 * n] * inv_v
    return QpParameters(theta, lo, hi)


class CoarseQp:
    """
    Matrices of QP (25) for one axis and horizon N, built once; vectors built per step.

    Condensed (eq. 26): J = 1/2 U~' H U~ + f' U~ + c with f = F_x x0 + F_y ys_bar, and the
    3N interval rows lo <= Ghat U~ + c(x0) <= hi (input, position, velocity blocks, each in
    the units of its limit). The one-sided rows of (26b) are G = [Ghat; -Ghat].
    Sparse: z = (U~, x~(k+1), ..., x~(k+N)) with the dynamics (25b) as equality rows.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, horizon_n: int,
                 axis: CoarseAxisConfig, cfg: MpcConfig) -> None:
        n = int(horizon_n)
        if n < 1:
            raise ValueError(f'horizon_n must be >= 1, got {horizon_n}')
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float).reshape(2)
        self.n = n
        self.axis = axis
        self.a = a
        self.b = b
        self.u_scale_nm = axis.u_max_nm      # u~ = u / u_max,s
        self.pos_scale_m = axis.stroke_m     # p~ = y / d_max,s
        self.vel_scale_mps = axis.v_max_mps  # v~ = v / v_max,s
        self.q1, self.q2, self.r = cfg.q1, cfg.q2, cfg.r

        # prediction (4a) x(k+i) = A^i x0 + sum_j A^(i-1-j) B u(k+j), i = 1..N
        phi = np.empty((n, 2, 2))
        powers_b = np.empty((n, 2))           # A^m B, m = 0..N-1
        ak = np.eye(2)
        vb = b.copy()
        for m in range(n):
            powers_b[m] = vb
            vb = a @ vb
            ak = a @ ak
            phi[m] = ak
        lag = np.arange(n)[:, None] - np.arange(n)[None, :]   # i-1-j
        gam = np.where((lag >= 0)[:, :, None], powers_b[np.clip(lag, 0, None)], 0.0)
        gam *= self.u_scale_nm                # response to normalised inputs
        self.phi_pos = phi[:, 0, :]           # (N, 2): y(k+i) free response [m per state]
        self.phi_vel = phi[:, 1, :]
        self.gam_pos = np.ascontiguousarray(gam[:, :, 0])   # (N, N) [m per u~]
        self.gam_vel = np.ascontiguousarray(gam[:, :, 1])   # (N, N) [m/s per u~]

        # cost (21) in U~: J = q1 |Gp U~ + Pp x0 - ys|^2 + q2 |Gv U~ + Pv x0|^2 + r u_max^2 |U~|^2
        gp, gv = self.gam_pos, self.gam_vel
        self.hess = 2.0 * (self.q1 * gp.T @ gp + self.q2 * gv.T @ gv
                           + self.r * self.u_scale_nm ** 2 * np.eye(n))
        self.f_x = 2.0 * (self.q1 * gp.T @ self.phi_pos + self.q2 * gv.T @ self.phi_vel)
        self.f_ys = -2.0 * self.q1 * gp.T

        # interval rows Ghat (3N, N): [u~; y / d_max,s; v / v_max,s]
        self.ghat = np.vstack((np.eye(n), gp / self.pos_scale_m, gv / self.vel_scale_mps))
        self.c_x = np.vstack((np.zeros((n, 2)), self.phi_pos / self.pos_scale_m,
                              self.phi_vel / self.vel_scale_mps))   # c(x0) = c_x x0
        self.row_count = 3 * n

        # sparse-form dynamics in normalised states: x~ = S^-1 x, S = diag(d_max,s, v_max,s)
        scale = np.array([self.pos_scale_m, self.vel_scale_mps])
        self.state_scale = scale
        self.a_n = a * (1.0 / scale)[:, None] * scale[None, :]    # S^-1 A S
        self.b_n = b * self.u_scale_nm / scale                     # S^-1 B u_max

    # ---- per-step vectors -------------------------------------------------------------------

    def parameters(self, x0: np.ndarray, horizon: AxisHorizon) -> QpParameters:
        """Return the QP data for state x0 = x_s(k) and the governor's horizon."""
        x0 = np.asarray(x0, dtype=float).reshape(2)
        if np.shape(horizon.ys_bar_m) != (self.n,):
            raise ValueError(f'ys_bar_m must have N = {self.n} values, got '
                             f'{np.shape(horizon.ys_bar_m)}')
        return merge_bounds(self.axis, horizon, x0)

    def linear_term(self, p: QpParameters) -> np.ndarray:
        """Return f of the condensed cost, (N,)."""
        return self.f_x @ p.x0 + self.f_ys @ p.ys_bar_m

    def cost_constant(self, p: QpParameters) -> float:
        """Return the constant c of the condensed cost (the cost of U = 0)."""
        e = self.phi_pos @ p.x0 - p.ys_bar_m
        v = self.phi_vel @ p.x0
        return float(self.q1 * e @ e + self.q2 * v @ v)

    def interval_bounds(self, p: QpParameters) -> tuple[np.ndarray, np.ndarray]:
        """Return (lo, hi), (3N,), of the normalised interval rows (u, then y, then v)."""
        return p.lo, p.hi

    # ---- the plan ---------------------------------------------------------------------------

    def rows(self, x0: np.ndarray, u_nm: np.ndarray) -> np.ndarray:
        """Return the normalised interval row values, (3N,), of torque plan u_nm (N,) from x0."""
        return self.ghat @ (np.asarray(u_nm, dtype=float) / self.u_scale_nm) + self.c_x @ x0

    def predict(self, x0: np.ndarray, u_nm: np.ndarray) -> np.ndarray:
        """Return the plan x_s(k..k+N), (N+1, 2), of torques u_nm (N,) from x0 (eq. 4a)."""
        x0 = np.asarray(x0, dtype=float).reshape(2)
        return self._plan_from_rows(x0, self.rows(x0, u_nm))

    def _plan_from_rows(self, x0: np.ndarray, rows: np.ndarray) -> np.ndarray:
        n = self.n
        out = np.empty((n + 1, 2))
        out[0] = x0
        np.multiply(rows[n:2 * n], self.pos_scale_m, out=out[1:, 0])
        np.multiply(rows[2 * n:], self.vel_scale_mps, out=out[1:, 1])
        return out

    def evaluate(self, p: QpParameters, u_nm: np.ndarray) -> tuple[np.ndarray, float, float]:
        """
        Return (plan_x (N+1, 2), J (21), largest row violation) of torque plan u_nm (N,).

        The violation is max(lo - r, r - hi, 0) over every interval row r, in units of the
        row's limit (u_max, d_max,s, v_max).
        """
        u = np.asarray(u_nm, dtype=float)
        rows = self.rows(p.x0, u)
        plan_x = self._plan_from_rows(p.x0, rows)
        e = plan_x[1:, 0] - p.ys_bar_m
        v = plan_x[1:, 1]
        cost = float(self.q1 * (e @ e) + self.q2 * (v @ v) + self.r * (u @ u))
        violation = max(float(np.max(p.lo - rows)), float(np.max(rows - p.hi)), 0.0)
        return plan_x, cost, violation

    def violation(self, p: QpParameters, u_nm: np.ndarray) -> np.ndarray:
        """
        Return the violation of every interval row by the plan u_nm, (3N,), normalised.

        Entry = max(lo - r, r - hi, 0) in units of the row's limit (u_max, d_max,s, v_max);
        order: u(k..k+N-1), y(k+1..k+N), v(k+1..k+N).
        """
        rows = self.rows(p.x0, u_nm)
        return np.maximum(np.maximum(p.lo - rows, rows - p.hi), 0.0)

    def cost(self, p: QpParameters, u_nm: np.ndarray) -> float:
        """Return J (21) of the torque plan u_nm (N,) [N m]."""
        return self.evaluate(p, u_nm)[1]

    # ---- eq. 26 ------------------------------------------------------------------------------

    def parametric_form(self) -> dict[str, np.ndarray]:
        """
        Return the matrices of (26) for theta = QpParameters.theta() and U~.

        min 1/2 U' Q_p U + theta' C_p' U + 1/2 theta' Omega_p theta s.t. G_p U <= S_p theta + W_p;
        keys 'Q_p', 'C_p', 'Omega_p', 'G_p', 'S_p', 'W_p'. W_p holds the constant input limits.
        """
        n = self.n
        n_theta = 2 + 5 * n
        c_p = np.zeros((n, n_theta))
        c_p[:, :2] = self.f_x
        c_p[:, 2:2 + n] = self.f_ys
        # constant of the cost: q1 |[Pp, -I] (x0, ys)|^2 + q2 |Pv x0|^2
        e_map = np.zeros((n, n_theta))
        e_map[:, :2] = self.phi_pos
        e_map[:, 2:2 + n] = -np.eye(n)
        v_map = np.zeros((n, n_theta))
        v_map[:, :2] = self.phi_vel
        omega_p = 2.0 * (self.q1 * e_map.T @ e_map + self.q2 * v_map.T @ v_map)
        # rows: Ghat U + c_x x0 <= hi  and  -Ghat U - c_x x0 <= -lo
        hi_map = np.zeros((3 * n, n_theta))
        lo_map = np.zeros((3 * n, n_theta))
        base = 2 + n                      # theta index of pos_lo; then pos_hi, vel_lo, vel_hi
        hi_map[n:2 * n, base + n:base + 2 * n] = np.eye(n) / self.pos_scale_m
        lo_map[n:2 * n, base:base + n] = np.eye(n) / self.pos_scale_m
        lo_map[2 * n:, base + 2 * n:base + 3 * n] = np.eye(n) / self.vel_scale_mps
        hi_map[2 * n:, base + 3 * n:base + 4 * n] = np.eye(n) / self.vel_scale_mps
        cx_map = np.zeros((3 * n, n_theta))
        cx_map[:, :2] = self.c_x
        w_half = np.concatenate((np.ones(n), np.zeros(2 * n)))
        return {
            'Q_p': self.hess.copy(),
            'C_p': c_p,
            'Omega_p': omega_p,
            'G_p': np.vstack((self.ghat, -self.ghat)),
            'S_p': np.vstack((hi_map - cx_map, cx_map - lo_map)),
            'W_p': np.concatenate((w_half, w_half)),
        }

    # ---- sparse form (OSQP) ------------------------------------------------------------------

    def sparse_matrices(self) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """
        Return (P, A) of min 1/2 z' P z + q' z s.t. l <= A z <= u, z = (U~, x~(k+1..k+N)).

        x~ = (y / d_max,s, v / v_max,s) interleaved per instant. Rows: 2N dynamics (25b)
        x~(i+1) - A~ x~(i) - B~ u~(i) = 0 (x~(0) moves to the bounds), then the 3N interval
        rows in the order u, then (y, v) per instant.
        """
        # imported here: an mpc process that only answers --help or refuses its parameters
        # never needs scipy (issue 17.4)
        import scipy.sparse as sp
        n = self.n
        p_diag = np.empty(3 * n)
        p_diag[:n] = 2.0 * self.r * self.u_scale_nm ** 2
        p_diag[n::2] = 2.0 * self.q1 * self.pos_scale_m ** 2
        p_diag[n + 1::2] = 2.0 * self.q2 * self.vel_scale_mps ** 2
        p_mat = sp.diags(p_diag, format='csc')
        # dynamics block (2N, 3N)
        dyn_u = sp.kron(sp.eye(n), self.b_n.reshape(2, 1))
        dyn_x = sp.eye(2 * n) - sp.kron(sp.eye(n, k=-1), self.a_n)
        dyn = sp.hstack((-dyn_u, dyn_x))
        a_mat = sp.vstack((dyn, sp.eye(3 * n))).tocsc()
        a_mat.sort_indices()
        return p_mat, a_mat

    def sparse_vectors(self, p: QpParameters, q: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray) -> None:
        """
        Fill q (3N,), l and u (5N,) of the sparse form for p, in place.

        Only the entries that depend on p are written: q of the positions, the first two
        dynamics rows and the state boxes (the caller keeps zeros and the +-1 input box).
        """
        n = self.n
        theta = p.theta
        np.multiply(theta[2:2 + n], -2.0 * self.q1 * self.pos_scale_m, out=q[n::2])
        lo[:2] = self.a_n @ (theta[:2] / self.state_scale)   # x~(k+1) - B~ u~(k) = A~ x~(k)
        hi[:2] = lo[:2]
        lo[3 * n::2] = p.lo[n:2 * n]
        lo[3 * n + 1::2] = p.lo[2 * n:]
        hi[3 * n::2] = p.hi[n:2 * n]
        hi[3 * n + 1::2] = p.hi[2 * n:]

    def sparse_cost_constant(self, p: QpParameters) -> float:
        """Return the constant that makes 1/2 z'Pz + q'z equal to J (21)."""
        return float(self.q1 * p.ys_bar_m @ p.ys_bar_m)
