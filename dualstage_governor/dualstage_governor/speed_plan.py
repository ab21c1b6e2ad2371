"""
Look-ahead speed search of the governor: the fastest speed scale its own plan can keep.

The bisect search of Governor (speed_search 'bisect') commits the largest scale s whose new
segment passes the checks with a stopping tail that brakes at once: a myopic test, since a
speed that can only be shed by braking now is committed, and the next steps must then brake
(FALLBACK) or slow down hard. The look-ahead search ('lookahead') asks more of a candidate:
its plan at s, continued for lookahead_steps coarse steps (or up to its next arrival), and
then stopped, must pass every check too (profile.continued_stopping_plan). Such a candidate
can keep its speed for the look-ahead, which is what eq. 20 (the distance covered) rewards
over more than one step. The scale is a monotone proxy of that distance; the search:

1. top = min(1, scale_growth x the last committed scale): committed if it passes ahead;
2. else the largest scale that passes ahead: bracketed from the last committed scale by
   geometric steps, then by bisection in log scale to rel_tol;
3. if no scale passes ahead, the top scale, else the slowest, if it passes the one-step test
   (the stopping tail brakes at once, as in bisect), else none (the governor follows its
   verified stopping tail, itself a look-ahead tail: the plan committed last goes on).

Either way what is committed passes the governor's checks with a verified stopping tail (the
look-ahead tail is itself one: it stops and holds), so the guarantees of docs/internals.md
(every committed step checked, termination, the fallback) do not depend on this search: it
only chooses among checked candidates. It makes at most max(max_evals, 2) + 2 evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Generic, Optional, Protocol, TypeVar


class Probe(Protocol):
    """What the search needs of an evaluated candidate."""

    scale: float   # speed scale s in (0, 1]
    ok: bool       # passes the checks with some verified stopping tail (committable)
    ahead: bool    # passes them with the look-ahead tail (keeps its plan for the look-ahead)


P = TypeVar('P', bound=Probe)


@dataclass(frozen=True)
class SpeedSearchConfig:
    """Bounds of the look-ahead search (from GovernorConfig)."""

    min_scale: float       # slowest scale tried (sigma ** max_slowdown_iters) [-]
    growth: float          # largest factor of growth of the scale per step [-] (>= 1)
    rel_tol: float         # bisection stops when hi / lo <= 1 + rel_tol [-]
    max_evals: int         # evaluations per step, at least 1 [-]

    def __post_init__(self) -> None:
        if not 0.0 < self.min_scale <= 1.0:
            raise ValueError(f'min_scale must be in (0, 1], got {self.min_scale!r}')
        if not self.growth >= 1.0:
            raise ValueError(f'growth must be >= 1, got {self.growth!r}')
        if not self.rel_tol > 0.0:
            raise ValueError(f'rel_tol must be > 0, got {self.rel_tol!r}')
        if self.max_evals < 1:
            raise ValueError(f'max_evals must be >= 1, got {self.max_evals!r}')


@dataclass(frozen=True)
class SpeedChoice(Generic[P]):
    """The result of one search: the candidate to commit (or None), the first failure."""

    chosen: Optional[P]        # passes ahead if any tried scale did, else the best one-step
    first_failed: Optional[P]  # the first candidate that did not pass ahead (for events)
    evaluations: int


def lookahead_search(evaluate: Callable[[float, bool], P], last_scale: float,
                     cfg: SpeedSearchConfig) -> SpeedChoice[P]:
    """
    Return the largest scale that passes ahead (see the module docstring), within cfg.

    evaluate(scale, one_step) returns a Probe; with one_step False the one-step test may be
    skipped when the look-ahead fails (ok is then False). Probes, at most cfg.max_evals
    (counting the one-step backups): the top scale; the last committed one; from there
    geometric steps (factor (1 + rel_tol)^(2^i)) up while it passes or down while it fails,
    which bracket the answer in a few probes when it is near the last scale (the common case:
    a cruise keeps its speed); then bisection in log scale to rel_tol. If no scale passes
    ahead, the top and then the slowest scale are tried with the one-step test.
    """
    evals = 0
    first_failed: Optional[P] = None

    def probe(scale: float, one_step: bool = False) -> P:
        nonlocal evals, first_failed
        cand = evaluate(scale, one_step)
        evals += 1
        if not cand.ahead:
            first_failed = first_failed or cand
        return cand

    step = 1.0 + cfg.rel_tol
    prev = max(cfg.min_scale, min(1.0, last_scale))
    hi = min(1.0, prev * cfg.growth)
    top = probe(hi)
    if top.ahead:
        return SpeedChoice(top, None, evals)
    best: Optional[P] = None
    if prev < hi:
        cand = probe(prev)
        if cand.ahead:
            best = cand
        else:
            hi = prev
    if best is None and cfg.min_scale < hi and evals < cfg.max_evals:
        cand = probe(cfg.min_scale)
        if cand.ahead:
            best = cand
        else:
            hi = cfg.min_scale
    if best is None:
        return SpeedChoice(_one_step_backup(probe, top.scale, cfg), first_failed, evals)
    while evals < cfg.max_evals and hi > best.scale * step:
        cand = probe(math.sqrt(best.scale * hi))
        if cand.ahead:
            best = cand
        else:
            hi = cand.scale
    return SpeedChoice(best, first_failed, evals)


def _one_step_backup(probe: Callable[[float, bool], P], top_scale: float,
                     cfg: SpeedSearchConfig) -> Optional[P]:
    """Return the top scale, else the slowest one, if it passes the one-step test."""
    for scale in dict.fromkeys((top_scale, cfg.min_scale)):
        cand = probe(scale, True)
        if cand.ok:
            return cand
    return None
