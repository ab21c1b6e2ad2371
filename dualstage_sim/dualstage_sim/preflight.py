"""
The run predicted before its first tick: the graph accepts a pattern only if its run passes.

Issue 16.4 asks for the beam within sim.target_tol_m of every target at its arrival tick on
every pattern the governor accepts. The fine loop makes every measured arrival exact
(dualstage_fine.arrival_plan), but what it cannot promise by construction (an arrival at a
coarse period's first ticks, a plan that does not exist) would only show as a miss in the
run, after the machine has moved. So the run is predicted at load (by bringup before it
starts any process, and by the sim node before its start gate when it runs alone): the
offline closed loop (closed_loop.run: the same governor, MPC, fine tracker and plants as the
graph; a lockstep graph reproduces it to rounding, tests/test_graph_lockstep.py) runs first,
and the pattern is refused before tick 0 when the predicted run fails the run's own verdict
(verdict.run_problems: a limit of either stage broken on the plants' trajectories, a target
missed at its arrival tick, an MPC step unsolved, the run unfinished or stalled). The refusal
names the pattern file, every missed target by its index and row (the beam error per axis
and the tick) and the broken limits; nothing is published or recorded.

What this makes true: on the simulated plant, every pattern the graph runs in lockstep lands
every arrival and holds every limit (the prediction is the run, to rounding). In realtime
mode and on a real machine it is a prediction: a node acting on late data, or a model error,
can still show as a miss, in its TargetArrival.

Cost: one offline run, e.g. 2.1 s of wall time for config/patterns/grid.csv (9 s of motion)
and 4 s for random.csv; `sim.preflight: false` skips it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Callable, Optional, Sequence

from dualstage_common.pattern import Pattern
from dualstage_sim.arrivals import arrivals_of_trajectory, TargetArrival
from dualstage_sim.scenario import Scenario
from dualstage_sim.verdict import run_problems, verdict_line


class PreflightRefusal(ValueError):
    """A pattern refused at load because its predicted run fails; the text says why."""


@dataclass(frozen=True)
class Preflight:
    """The predicted run's verdict: what fails (nothing: accepted) and its arrivals."""

    problems: tuple[str, ...]           # verdict.run_problems of the predicted run
    missed: tuple[str, ...]             # one line per missed target (arrivals.missed_targets)
    arrivals: tuple[TargetArrival, ...]  # every predicted arrival, visit order
    inspection_time_s: Optional[float]  # [s] the predicted run's inspection time
    wall_s: float                       # [s] wall time of the prediction
    arrival_plans: dict[str, int] = field(default_factory=dict)   # RunResult.arrival_plans

    @property
    def accepted(self) -> bool:
        """Return True if the predicted run passes (every limit met, every target reached)."""
        return not self.problems

    def refusal(self, pattern_file: str) -> str:
        """Return the refusal's text: the file, the reasons, each missed target by row."""
        lines = [f'{pattern_file}: refused at load: its predicted run fails '
                 f'({verdict_line(list(self.problems))})']
        lines += [f'  {pattern_file}: {m}' for m in self.missed]
        lines.append('  (sim.preflight: the offline run of the same cores; '
                     'simulate records it for a look)')
        return '\n'.join(lines)

    def summary(self) -> str:
        """Return a one-line account of an accepted prediction."""
        t = self.inspection_time_s
        plans = self.arrival_plans.get('planned', 0)
        return (f'preflight: the predicted run passes: {len(self.arrivals)} arrivals '
                f'({plans} fine ticks planned for them), inspection {t:.3f} s, predicted '
                f'in {self.wall_s:.1f} s wall'
                if t is not None else f'preflight: {verdict_line(list(self.problems))}')


def missed_lines(arrivals: Sequence[TargetArrival], pattern: Pattern,
                 visit_order: Sequence[int], tol_m: float) -> list[str]:
    """
    Return one line per target missed at its arrival tick (or never arrived), visit order.

    Each names the target by its index in the file and its row (Pattern.row_name), the beam
    error (Euclidean and per axis) and the tick.
    """
    by_visit = {a.visit: a for a in arrivals}
    out = []
    for v, index in enumerate(visit_order):
        a = by_visit.get(v)
        name = pattern.row_name(int(index))
        if a is None:
            out.append(f'{name}: never arrived (the run ended first)')
        elif not a.reached:
            ex, ey = a.beam_error_m
            out.append(f'{name}: beam error {math.hypot(ex, ey):.3g} m > sim.target_tol_m '
                       f'{tol_m:g} m at its arrival tick {a.tick} (x {ex:.3g} m, y {ey:.3g} m)')
    return out


def predict(scenario: Scenario, pattern: Pattern,
            progress: bool | None | Callable[[str], None] = None) -> Preflight:
    """
    Run the offline closed loop of `pattern` (file order; the governor's visit order applies)
    and return its verdict. progress goes to closed_loop.run (a callable receives the lines).
    """
    from dualstage_sim.closed_loop import run
    wall0 = time.perf_counter()
    if callable(progress):
        sink = progress
        progress = lambda line: sink(line.removeprefix('simulate: '))   # noqa: E731
    result = run(scenario, pattern, progress=progress)
    arrivals = arrivals_of_trajectory(result.trajectory)
    missed = missed_lines(arrivals, pattern, result.trajectory.visit_order,
                          scenario.sim.target_tol_m)
    problems = run_problems(result.metrics)
    if not result.finished:
        problems.append('the run did not finish' +
                        (' (governor STALLED)' if result.stalled else ' (sim.max_run_time_s)'))
    return Preflight(tuple(problems), tuple(missed), tuple(arrivals),
                     result.metrics.get('inspection_time_s'), time.perf_counter() - wall0,
                     dict(result.arrival_plans))
