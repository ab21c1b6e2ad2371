"""
Commands for the ticks before an arrival that keep the arrival exact (issue 16.4).

The beam is on a target at its arrival tick m exactly when the fine command of tick m - 1 is
the one-step inverse onto r(m) = ref(m) - y_s(m) (zoh_inverse), i.e. when that command holds
|y_f''| <= a_max,f over its tick. Tracking every tick exactly is the plan with zero beam
error, but it can leave the last tick needing more than a_max,f: measured on the default
grid, the clip acted on the tick before 60 arrivals (peak ratio 1.088) and left beam errors of
1.6-3.3 um there. What the last tick needs depends on the fine state it starts from, which
the ticks before it set: this module chooses the commands of up to `depth` ticks before the
last one so that every tick of the plan holds a_max,f (the same peak bound as
ZohInverse.safe_command) and the last tick's one-step inverse lands on r(m) exactly.

- The targets of the ticks up to m are known exactly inside a coarse period: ref is committed
  a period ahead and y_s follows the held torque (FineTracker), so a plan can reach from the
  current tick to any arrival up to the period's end.
- Depth 1 (command of tick m - 2 free): tick m - 2's rows and tick m - 1's rows (its command
  the inverse from the state that m - 2's command leaves, affine in that command) are each
  an interval of the free command; the plan takes the point of their intersection nearest
  the tracking command. Exact, a few vector operations.
- Depth 2 (tick m - 3 free as well): the command of tick m - 3 is scanned over its own
  interval (CANDIDATES points plus the tracking command), each with the depth-1 interval of
  the state it leaves; the candidate with the least squared beam error at the two
  intermediate ticks is taken.
- Deeper (every tick up to the arrival free, when steps 1-2 find nothing): a linear program
  over the commands of all n ticks ahead (scipy's HiGHS): the acceleration rows of every tick
  (the states affine in the commands), the stroke at every tick, the arrival as an
  equality, and the least sum of |beam error| at the ticks before it. It costs milliseconds,
  so it runs only where the cheap depths fail (none of the config patterns with the defaults;
  the default grid with speed_search bisect and no cruise cap: 4 arrivals), and its plan is
  kept and followed while the measured state is the one it predicted.
- Every plan is checked tick by tick with safe_command's own test (amplitude or peak bound
  within a_max,f) before it is used, its rows' limit shrunk by the chord excursion as in
  safe_command, and its positions at the ticks within the target clamp of the stroke; a plan
  that fails is not used (the tracking command and safe_command's clip apply as before).
- The plan is recomputed at every tick from the measured state (receding): the remainder of
  the previous tick's plan is one of the candidates, so a plan found stays found on the
  model (up to rounding), and a model error is answered from the state it left.

The plan is a pure function of the measured state and the targets, so the offline loop and
the fine node compute the same commands (bit-exact lockstep reproduction).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

from dualstage_fine.zoh_inverse import RowGains, ZohInverse

CANDIDATES = 24            # [-] depth 2: commands of tick m - 3 tried across its interval
LIMIT_SHRINK = 1.01        # [-] rows' limit: a_max,f - 1.01 x the chord excursion
LP_MARGIN = 1e-3           # [-] the LP's rows at a_max,f (1 - LP_MARGIN), then the exact check
STATE_MATCH_M = 1e-12      # [m] (and [m/s] x Tf) a kept LP plan is followed from its state


def warm_up_linear_program() -> None:
    """Load and run scipy's LP once (0.2 s the first time), so no tick pays for it."""
    from scipy.optimize import linprog
    linprog([1.0], A_ub=[[-1.0]], b_ub=[0.0], bounds=[(None, None)], method='highs')


@dataclass(frozen=True)
class ArrivalPlan:
    """Commands [m] of the ticks from now to the arrival's last tick, with their states."""

    commands_m: tuple[float, ...]          # one per tick, the last one the one-step inverse
    states: tuple[tuple[float, float], ...]  # (pos [m], vel [m/s]) at the start of each tick


class ArrivalPlanner:
    """One fine axis: plans that make the one-step inverse of an arrival's last tick clip-free."""

    def __init__(self, inverse: ZohInverse, a_max_mps2: float, stroke_bound_m: float,
                 depth: int = 2) -> None:
        if depth not in (1, 2):
            raise ValueError(f'depth must be 1 or 2, got {depth}')
        if not a_max_mps2 > 0.0 or not stroke_bound_m > 0.0:
            raise ValueError(f'a_max_mps2 and stroke_bound_m must be > 0, got {a_max_mps2}, '
                             f'{stroke_bound_m}')
        self.inverse = inverse
        self.a_max_mps2 = float(a_max_mps2)
        self.stroke_bound_m = float(stroke_bound_m)   # [m] every planned tick's |y_f| bound
        self.depth = depth
        # tick B's rows per unit of tick A's command: x' moves by B, u' by -(A[0] . B) / B0
        c, d = inverse.acceleration_rows
        b = inverse.b_vector
        self._tick_b_rows = RowGains(c @ b + d * (-(inverse.a_matrix[0] @ b) / b[0]))
        self.reset()

    def reset(self) -> None:
        """Forget the kept plan and zero the counters."""
        self.planned = 0           # ticks whose tracking commands were replaced by a plan
        self.unplannable = 0       # ticks whose tracking clips and no plan was found
        self.lp_solved = 0         # linear programs that gave a plan
        self._kept: Optional[ArrivalPlan] = None   # the last LP plan (followed while exact)
        self._kept_targets: tuple[float, ...] = ()

    def clip_free(self, pos_m: float, vel_mps: float, u_m: float) -> bool:
        """Return True if u holds a_max,f over the tick (safe_command's own test)."""
        inv, a_max = self.inverse, self.a_max_mps2
        return (inv.amplitude_mps2(pos_m, vel_mps, u_m) <= a_max
                or inv.peak_acceleration_mps2(pos_m, vel_mps, u_m) <= a_max)

    def tracking(self, pos_m: float, vel_mps: float,
                 targets_m: Sequence[float]) -> Optional[ArrivalPlan]:
        """Return the plan that tracks every target exactly if all its ticks are clip-free."""
        inv = self.inverse
        commands, states = [], []
        p, v = pos_m, vel_mps
        for r in targets_m:
            u = inv.command_to(r, p, v)
            if not self.clip_free(p, v, u):
                return None
            commands.append(u)
            states.append((p, v))
            p, v = inv.next_state(p, v, u)
        return ArrivalPlan(tuple(commands), tuple(states))

    def plan(self, pos_m: float, vel_mps: float,
             targets_m: Sequence[float]) -> Optional[ArrivalPlan]:
        """
        Return clip-free commands from (pos, vel) whose last tick lands on targets_m[-1].

        targets_m: r(j+1) .. r(m), the targets of the coming ticks up to the arrival m. The
        exact tracking plan when it is clip-free; else a plan whose last `depth` ticks before
        the final one are free; else (more than depth + 1 ticks) the kept LP plan or a new
        one; None if none exists (then nothing is planned).
        """
        n = len(targets_m)
        plan = self.tracking(pos_m, vel_mps, targets_m)
        if plan is not None or n < 2:
            return plan
        inv = self.inverse
        # the ticks before the free ones track exactly (they must be clip-free themselves)
        for free in range(1, min(self.depth, n - 1) + 1):
            head = n - 1 - free
            lead = self.tracking(pos_m, vel_mps, targets_m[:head])
            if lead is None:
                continue
            p, v = (inv.next_state(*lead.states[-1], lead.commands_m[-1]) if head
                    else (pos_m, vel_mps))
            tail = self._free_tail(p, v, targets_m[head:], free)
            if tail is not None:
                self.planned += 1
                return ArrivalPlan(lead.commands_m + tail.commands_m, lead.states + tail.states)
        plan = self._kept_plan(pos_m, vel_mps, targets_m)
        if plan is None and n > self.depth + 1:
            plan = self._linear_program(pos_m, vel_mps, targets_m)
            if plan is not None:
                self.lp_solved += 1
        if plan is not None:
            self.planned += 1
            self._kept = ArrivalPlan(plan.commands_m[1:], plan.states[1:])
            self._kept_targets = tuple(targets_m[1:])
            return plan
        self.unplannable += 1
        return None

    def _kept_plan(self, pos_m: float, vel_mps: float,
                   targets_m: Sequence[float]) -> Optional[ArrivalPlan]:
        """Return the rest of the last LP plan if this tick is the state it predicted."""
        kept = self._kept
        self._kept = None
        if kept is None or not kept.commands_m:
            return None
        p, v = kept.states[0]
        tol_v = STATE_MATCH_M / self.inverse.tf_s
        same = len(targets_m) == len(self._kept_targets) and all(
            abs(a - b) <= STATE_MATCH_M for a, b in zip(targets_m, self._kept_targets))
        if same and abs(p - pos_m) <= STATE_MATCH_M and abs(v - vel_mps) <= tol_v:
            return kept
        return None

    def _linear_program(self, pos_m: float, vel_mps: float,
                        targets_m: Sequence[float]) -> Optional[ArrivalPlan]:
        """Return the LP plan over every tick up to the arrival (module docstring), or None."""
        from scipy.optimize import linprog
        inv = self.inverse
        n = len(targets_m)
        a, b = inv.a_matrix, inv.b_vector
        c_rows, d_rows = inv.acceleration_rows
        # x_l = free_l + gain_l @ u (l = 0..n): the states affine in the n commands
        free = np.zeros((n + 1, 2))
        gain = np.zeros((n + 1, 2, n))
        free[0] = (pos_m, vel_mps)
        for k in range(n):
            free[k + 1] = a @ free[k]
            gain[k + 1] = a @ gain[k]
            gain[k + 1][:, k] += b
        r = np.asarray(targets_m, dtype=float)
        nv = n + (n - 1)                 # the commands, then |beam error| bounds e_1..e_{n-1}
        cost = np.concatenate([np.zeros(n), np.ones(n - 1)])
        a_lim = self.a_max_mps2 * (1.0 - LP_MARGIN)
        for _ in range(3):
            rows, rhs = [], []
            for k in range(n):
                acc_free = c_rows @ free[k]                  # (M+1,)
                acc_gain = c_rows @ gain[k]                  # (M+1, n)
                acc_gain[:, k] += d_rows
                block = np.zeros((len(acc_free), nv))
                block[:, :n] = acc_gain
                rows += [block, -block]
                rhs += [a_lim - acc_free, a_lim + acc_free]
            for k in range(1, n):
                pos_row = np.zeros((1, nv))
                pos_row[0, :n] = gain[k][0]
                stroke = self.stroke_bound_m
                rows += [pos_row, -pos_row]
                rhs += [[stroke - free[k][0]], [stroke + free[k][0]]]
                err = pos_row.copy()
                err[0, n + k - 1] = -1.0               # y_k - r_k <= e_k
                neg = -pos_row.copy()
                neg[0, n + k - 1] = -1.0               # r_k - y_k <= e_k
                rows += [err, neg]
                rhs += [[r[k - 1] - free[k][0]], [free[k][0] - r[k - 1]]]
            eq = np.zeros((1, nv))
            eq[0, :n] = gain[n][0]
            try:
                res = linprog(cost, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs), A_eq=eq,
                              b_eq=[r[-1] - free[n][0]],
                              bounds=[(None, None)] * n + [(0.0, None)] * (n - 1),
                              method='highs')
            except ValueError:
                return None
            if res.status != 0:
                return None
            u = res.x[:n]
            # the last command is the one-step inverse from the state the others leave
            states, commands = [], []
            p, v = pos_m, vel_mps
            for k in range(n):
                uk = inv.command_to(r[-1], p, v) if k == n - 1 else float(u[k])
                states.append((p, v))
                commands.append(uk)
                p, v = inv.next_state(p, v, uk)
            amp = max(inv.amplitude_mps2(*x, uk) for x, uk in zip(states, commands))
            if all(self.clip_free(*x, uk) for x, uk in zip(states, commands)) and \
                    all(abs(x[0]) <= self.stroke_bound_m for x in states[1:]):
                return ArrivalPlan(tuple(commands), tuple(states))
            a_lim = self.a_max_mps2 - LIMIT_SHRINK * inv.excursion_per_amplitude * amp - \
                self.a_max_mps2 * LP_MARGIN
        return None

    # -- the free ticks --------------------------------------------------------------------

    def _one_free(self, p: float, v: float, r_end: float,
                  a_lim_mps2: float) -> tuple[float, float] | None:
        """
        Return the interval of tick A's command w after which tick B's inverse onto r_end holds.

        Tick A starts at (p, v) under w; tick B starts at x' = A x + B w under the one-step
        inverse u' = (r_end - A[0] x') / B0, both affine in w, and so are the rows of both.
        """
        inv = self.inverse
        lo_a, hi_a = inv.acceleration_interval(p, v, a_lim_mps2)
        c, d = inv.acceleration_rows
        x0 = inv.a_matrix @ np.array([p, v])
        u0 = (r_end - inv.a_matrix[0] @ x0) / inv.b_vector[0]
        lo_b, hi_b = self._tick_b_rows.interval(c @ x0 + d * u0, a_lim_mps2)
        lo, hi = max(lo_a, lo_b), min(hi_a, hi_b)
        return (lo, hi) if lo <= hi else None

    def _free_tail(self, p: float, v: float, targets_m: Sequence[float],
                   free: int) -> Optional[ArrivalPlan]:
        """Return a checked plan over len(targets_m) = free + 1 ticks, or None."""
        inv = self.inverse
        excursion = inv.excursion_per_amplitude
        best: Optional[ArrivalPlan] = None
        best_cost = math.inf
        if free == 1:
            starts = [(p, v, (), ())]
        else:
            lo, hi = inv.acceleration_interval(p, v, self.a_max_mps2 * (1.0 - 4.0 * excursion))
            if lo > hi:
                return None
            track = inv.command_to(targets_m[0], p, v)
            grid = np.linspace(lo, hi, CANDIDATES)
            cands = sorted(set([min(max(track, lo), hi), *map(float, grid)]),
                           key=lambda u: abs(u - track))
            starts = []
            for u in cands:
                if self.clip_free(p, v, u):
                    q = inv.next_state(p, v, u)
                    starts.append((q[0], q[1], (u,), ((p, v),)))
        r_mid, r_end = targets_m[-2], targets_m[-1]
        for p1, v1, head_u, head_x in starts:
            a_lim = self.a_max_mps2
            for _ in range(3):
                found = self._one_free(p1, v1, r_end, a_lim)
                if found is None:
                    break
                track = inv.command_to(r_mid, p1, v1)
                w = min(max(track, found[0]), found[1])
                p2, v2 = inv.next_state(p1, v1, w)
                u_end = inv.command_to(r_end, p2, v2)
                if self.clip_free(p1, v1, w) and self.clip_free(p2, v2, u_end) and \
                        abs(p1) <= self.stroke_bound_m and abs(p2) <= self.stroke_bound_m:
                    cost = (p2 - r_mid) ** 2 + sum(
                        (x[0] - r) ** 2 for x, r in zip(head_x[1:] + ((p1, v1),),
                                                        targets_m[:-2]))
                    if cost < best_cost:
                        best_cost = cost
                        best = ArrivalPlan(head_u + (w, u_end),
                                           head_x + ((p1, v1), (p2, v2)))
                    break
                amp = max(inv.amplitude_mps2(p1, v1, w), inv.amplitude_mps2(p2, v2, u_end))
                a_lim = self.a_max_mps2 - LIMIT_SHRINK * excursion * amp
            if best is not None and free == 1:
                break
        return best
