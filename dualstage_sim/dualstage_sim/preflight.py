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
import time
from typing import Callable, Optional

from dualstage_common.pattern import Pattern
from dualstage_sim.arrivals import arrivals_of_trajectory, missed_targets, TargetArrival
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
        """Return a one-line account of the prediction."""
        if not self.accepted:     # an accepted run has an inspection time (run_problems)
            return f'preflight: the predicted run fails ({verdict_line(list(self.problems))})'
        plans = self.arrival_plans.get('planned', 0)
        return (f'preflight: the predicted run passes: {len(self.arrivals)} arrivals '
                f'({plans} fine ticks planned for them), inspection '
                f'{self.inspection_time_s:.3f} s, predicted in {self.wall_s:.1f} s wall')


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
    missed = missed_targets(arrivals, result.trajectory.visit_order, pattern.row_name,
                            scenario.sim.target_tol_m)
    problems = run_problems(result.metrics)
    if result.unfinished:
        problems.append(result.unfinished)
    return Preflight(tuple(problems), tuple(missed), tuple(arrivals),
                     result.metrics.get('inspection_time_s'), time.perf_counter() - wall0,
                     dict(result.arrival_plans))
