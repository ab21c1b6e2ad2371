"""
Whole-pattern planning of the governor: run candidate plans before step 0, keep the fastest.

The governor is open loop in the stages: its step() takes no measurement, and what it commits
depends only on the pattern, the parameters and what it committed before (ref, ys_bar and
the terminal boxes of eq. 10-19). So a whole run can be computed before it starts, and the
same inputs give the same run again, bit for bit. The look-ahead speed search is still greedy
per step: the fastest scale its look-ahead admits at each step. A speed limit it does not
need (the cruise cap of eq. 19's steady cruise) can still make it faster on some patterns,
since it then commits other speeds and every later move starts from another state (an
8-point serpentine: 0.31 s with the cap, 0.42 s without).

plan_pattern runs candidate governors (configs that differ only in such shaping limits) in
turn, one step each, up to the time their ref rests on the last target plus its dwell (eq. 9's
arrival of the last target: the inspection time of the plan), and keeps the earliest; ties
keep the candidate listed first, the capped plan (candidate_configs): the cap is removed only
where that makes the plan faster, and a tie then runs the capped governor's own run, beam
and all (the plan's time is ref's; the closed loop's inspection time adds the beam's settling
at the last target, which two tied plans need not share). A candidate whose committed
ref has reached the best time found so far without arriving can only be slower: it is stopped
there (pruned). A stalled candidate loses. The governor then runs the chosen configuration
(dualstage_governor.governor.Governor), which commits exactly the planned steps.

Guarantee: the chosen plan's time is the minimum over the candidates that arrive; with the
capped plan as a candidate, the governor without the cap is never slower than the capped one
(one plan), by construction, and on a tie it is the capped run itself. Each candidate's run
is a normal governor run (every commit checked, the fallback, liveness), so the planned run
keeps every guarantee of docs/internals.md: planning only chooses among such runs.
Planning terminates: each candidate arrives, stalls (liveness: STALLED after stall_steps steps
without progress) or is pruned.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
import sys
import time
from typing import Callable, Optional, Protocol, Sequence

from dualstage_governor.config import GovernorConfig

PROGRESS_AFTER_S = 1.0     # [s] wall time of planning after which progress lines are printed
PROGRESS_EVERY_S = 1.0     # [s] wall time between two progress lines


class PlanRun(Protocol):
    """What planning needs of a candidate governor run."""

    def step(self) -> object:
        """Commit the next coarse step."""

    @property
    def stalled(self) -> bool:
        """Return True once the run reported STALLED."""

    @property
    def planned_done_s(self) -> Optional[float]:
        """Return when ref rests on the last target plus its dwell [s], once committed."""

    @property
    def committed_until_s(self) -> float:
        """Return the time up to which ref is committed [s]."""


@dataclass(frozen=True)
class PlanOutcome:
    """One candidate's planned run."""

    label: str                      # what the candidate is (e.g. 'cruise cap off')
    done_s: Optional[float]         # [s] ref on the last target plus its dwell; None: none
    steps: int                      # coarse steps stepped while planning
    end: str                        # 'arrived', 'pruned' (slower than the best) or 'stalled'
    wall_s: float                   # [s] wall time spent planning this candidate


@dataclass(frozen=True)
class PatternPlan:
    """The result of planning: the chosen candidate and every candidate's outcome."""

    chosen: int                     # index of the chosen candidate
    config: GovernorConfig          # the chosen candidate's configuration
    outcomes: tuple[PlanOutcome, ...]
    wall_s: float                   # [s] wall time of the whole planning

    def summary(self) -> str:
        """Return one line: every candidate's time and the choice."""
        parts = []
        for o in self.outcomes:
            t = f'{o.done_s:.3f} s' if o.done_s is not None else \
                f'{o.end} after {o.steps} steps'
            parts.append(f'{o.label}: {t}')
        return (f'planned {len(self.outcomes)} candidates in {self.wall_s:.1f} s wall: '
                + ', '.join(parts) + f'; running {self.outcomes[self.chosen].label}')


def candidate_configs(cfg: GovernorConfig) -> tuple[tuple[str, GovernorConfig], ...]:
    """
    Return the (label, config) candidates of cfg, each with planning off, in tie order.

    One candidate (cfg itself) if planning is off: plan_cruise_cap_factor 0, equal to
    cruise_cap_factor, or speed_search 'paper' (Algorithm 1 ignores the cap). Else two: cfg
    with cruise_cap_factor = plan_cruise_cap_factor (the capped plan, first: it wins ties),
    then cfg itself.
    """
    alt = cfg.plan_cruise_cap_factor
    if alt <= 0.0 or alt == cfg.cruise_cap_factor or cfg.speed_search == 'paper':
        return (('own plan', cfg),)
    return ((_cap_label(alt), replace(cfg, cruise_cap_factor=alt, plan_cruise_cap_factor=0.0)),
            (_cap_label(cfg.cruise_cap_factor), replace(cfg, plan_cruise_cap_factor=0.0)))


def _cap_label(factor: float) -> str:
    return 'cruise cap off' if factor <= 0.0 else f'cruise cap {factor:g}'


def plan_pattern(candidates: Sequence[tuple[str, GovernorConfig]],
                 make: Callable[[GovernorConfig], PlanRun],
                 progress: Optional[Callable[[str], None]] = None,
                 always_summarize: bool = False) -> PatternPlan:
    """
    Plan every candidate (see the module docstring); return the plan with the earliest time.

    Ties, and a plan in which no candidate arrives (all stalled), choose the first candidate.

    make(config) builds a candidate's governor (its constructor commits steps 1..N). progress
    receives a line every PROGRESS_EVERY_S once planning has lasted PROGRESS_AFTER_S of wall
    time, and a final summary then (always, with always_summarize: a node's log) (None:
    print them on stderr).
    """
    if not candidates:
        raise ValueError('plan_pattern needs at least one candidate')
    sink = progress if progress is not None else _stderr
    t0 = time.perf_counter()
    last_line = -math.inf
    runs: list[PlanRun] = []
    walls = [0.0] * len(candidates)
    for i, (_, c) in enumerate(candidates):
        t = time.perf_counter()
        runs.append(make(c))
        walls[i] += time.perf_counter() - t
    steps = [0] * len(candidates)
    ends: list[Optional[str]] = [None] * len(candidates)
    done: list[Optional[float]] = [None] * len(candidates)
    best = math.inf
    while any(e is None for e in ends):
        for i, r in enumerate(runs):
            if ends[i] is not None:
                continue
            t = time.perf_counter()
            if r.planned_done_s is not None:
                ends[i], done[i] = 'arrived', float(r.planned_done_s)
                best = min(best, done[i])
            elif r.stalled:
                ends[i] = 'stalled'
            elif r.committed_until_s >= best:
                ends[i] = 'pruned'      # arrives after its committed ref: later than best
            else:
                r.step()
                steps[i] += 1
            walls[i] += time.perf_counter() - t
        now = time.perf_counter() - t0
        if now >= PROGRESS_AFTER_S and now - last_line >= PROGRESS_EVERY_S:
            last_line = now
            sink('governor: planning the pattern: ' + ', '.join(
                f'{lab} at t = {r.committed_until_s:.2f} s of ref' + (f' ({e})' if e else '')
                for (lab, _), r, e in zip(candidates, runs, ends)) + f', wall {now:.1f} s')
    arrived = [i for i in range(len(candidates)) if done[i] is not None]
    chosen = min(arrived, key=lambda i: (done[i], i)) if arrived else 0
    plan = PatternPlan(chosen, candidates[chosen][1], tuple(
        PlanOutcome(lab, done[i], steps[i], ends[i] or 'arrived', walls[i])
        for i, (lab, _) in enumerate(candidates)), time.perf_counter() - t0)
    if always_summarize or plan.wall_s >= PROGRESS_AFTER_S:
        sink('governor: ' + plan.summary())
    return plan


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
