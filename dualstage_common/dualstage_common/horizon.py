"""
What the governor hands out each coarse step k: the contract between Problem 1 and Problem 2.

Indexing (one axis): coarse step m is the instant m Ts; fine tick i is the instant i Tf, with
i = m Nf at coarse step m. Period m is the interval [(m-1) Ts, m Ts]; its bounds are
ref_max(m) = max ref(i), ref_min(m) = min ref(i) over i = (m-1) Nf ... m Nf (eq. 18).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import enum

import numpy as np


class GovernorStatus(enum.IntEnum):
    """State of the governor after a step."""

    NOMINAL = 0       # the step was committed on the nominal (full-speed) profile
    SLOWED = 1        # committed after a slowdown (speed scale < 1)
    FALLBACK = 2      # committed on the verified safe stopping tail
    FINISHED = 3      # the reference visited every target and rests (the plan is done)
    STALLED = 4       # could not resume within the step budget (run should stop)


class EventKind(enum.IntEnum):
    """Kinds of governor events (published on /dualstage/events)."""

    SLOWDOWN = 0
    FALLBACK = 1
    TARGET_REACHED = 2
    FINISHED = 3
    STALLED = 4
    HALTED = 5        # governor node: the state reports a safe stop, no more commits
    ABORTED = 6       # sim node: the run ended after a safe stop


@dataclass(frozen=True)
class GovernorEvent:
    """Something the governor did or saw at coarse step `step`."""

    kind: EventKind
    step: int                 # coarse step k at which it was decided
    target_index: int = -1    # target concerned (-1: none)
    speed_scale: float = 1.0  # speed/acceleration scale of the profile committed
    cause: str = ''           # human-readable reason (which condition failed, where)


@dataclass(frozen=True)
class AxisHorizon:
    """
    One axis of the MPC's horizon at step k (all lengths fixed by N).

    ys_bar_m[i-1] = ys_bar(k+i), i = 1..N (eq. 10);
    ref_max_m[i-1], ref_min_m[i-1] = ref_max/min(k+i), i = 1..N+1 (eq. 18; the last one
    closes the output constraints (25g, 25i) at i = N);
    terminal = x_bar_s(k+N) = (position [m], velocity [m/s]); the terminal set (14) is
    |x - terminal| <= (delta_pos_m, delta_vel_mps);
    stroke_bound_m: the tightened fine stroke d used in (19) and (25f-25i)
    (d_max,f minus the inter-sample margin).
    Chord form of the stroke rows (issue 13.1; both None: the per-period form of ref_max/min):
    ref_pos_m[i-1] = ref(k+i), the ref sample at the instant (k+i) Ts, i = 1..N;
    chord_dev_m[i-1] = w(k+i), i = 1..N+1: the largest |ref - chord of ref| over the fine
    samples of period k+i (the chord joins ref((k+i-1) Ts) and ref((k+i) Ts)).
    """

    ys_bar_m: np.ndarray       # (N,)
    ref_max_m: np.ndarray      # (N+1,)
    ref_min_m: np.ndarray      # (N+1,)
    terminal: np.ndarray       # (2,) position [m], velocity [m/s]
    delta_pos_m: float
    delta_vel_mps: float
    stroke_bound_m: float
    ref_pos_m: np.ndarray | None = None     # (N,) [m]
    chord_dev_m: np.ndarray | None = None   # (N+1,) [m]

    @property
    def chord_form(self) -> bool:
        """Return True if the horizon carries the chord form of the stroke rows."""
        return self.ref_pos_m is not None and self.chord_dev_m is not None

    @property
    def horizon_n(self) -> int:
        """Return N."""
        return int(self.ys_bar_m.shape[0])


@dataclass(frozen=True)
class CoarseHorizon:
    """Both axes of the horizon for MPC step k."""

    k: int
    x: AxisHorizon
    y: AxisHorizon

    def __iter__(self):
        """Iterate over (x, y)."""
        return iter((self.x, self.y))

    def __getitem__(self, index: int) -> AxisHorizon:
        """Return axis 0 (x) or 1 (y)."""
        return (self.x, self.y)[index]


@dataclass(frozen=True)
class CoarseStep:
    """
    Everything the governor publishes for coarse step k.

    ref_*: the Nf fine samples i = k Nf + j, j = 0..Nf-1, of the coming period [k Ts, (k+1) Ts]
    (shape (Nf, 2), columns x, y) that the fine stage tracks; ref_max_m / ref_min_m (2,): the
    bounds of that period (eq. 18); horizon: what the MPC needs at step k.
    next_ref_pos_m (2,): ref of tick (k+1) Nf, the next period's first sample (already
    committed): the target of the period's last fine tick one tick ahead (None: unknown);
    next_ref_vel_mps (2,) its velocity (the fine stage plans an arrival there).
    """

    k: int
    ref_pos_m: np.ndarray      # (Nf, 2)
    ref_vel_mps: np.ndarray    # (Nf, 2)
    ref_acc_mps2: np.ndarray   # (Nf, 2)
    ref_max_m: np.ndarray      # (2,)
    ref_min_m: np.ndarray      # (2,)
    horizon: CoarseHorizon
    status: GovernorStatus
    speed_scale: float = 1.0
    events: tuple[GovernorEvent, ...] = field(default_factory=tuple)
    next_ref_pos_m: np.ndarray | None = None   # (2,)
    next_ref_vel_mps: np.ndarray | None = None  # (2,)

    @property
    def finished(self) -> bool:
        """Return True once every target is reached and the reference is at rest."""
        return self.status == GovernorStatus.FINISHED
