"""
The whole closed loop without ROS: governor -> MPC -> fine PID -> plants (docs/internals.md).

Order within coarse step k: governor.step() -> mpc.solve(x_s(k Ts), horizon) -> for each of
the Nf fine ticks i = k Nf + j: fine target = ref(i) - y_s(i) (eq. 1), fine.step -> plants
advance Tf with the coarse torque held (ZOH). The same core objects as the ROS nodes.

The fine target's velocity is ref' - y_s' (measured); its acceleration is the mean ref
acceleration over the coming tick (dualstage_fine.target.tick_mean_acceleration, from the
period's samples) minus the coarse acceleration of eq. 3 under the held torque at the tick's
start. The run is recorded as a dualstage_sim.trajectory.Trajectory, the same record a
recording gives (dualstage_sim.recording).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable, Protocol

import numpy as np

from dualstage_common.horizon import CoarseHorizon, CoarseStep, GovernorEvent, GovernorStatus
from dualstage_common.pattern import Pattern
from dualstage_fine.tracker import FineTracker
from dualstage_mpc.mpc import applied_torques_nm
from dualstage_sim.metrics import compute_metrics
from dualstage_sim.plants import DualStagePlant
from dualstage_sim.scenario import Scenario
from dualstage_sim.trajectory import load_trajectory, Trajectory, TRAJECTORY_FILE
from dualstage_sim.trajectory import fine_accelerations_mps2, TrajectoryBuilder

__all__ = ['load_trajectory', 'METRICS_FILE', 'metrics_json', 'run', 'RunResult',
           'TRAJECTORY_FILE']

METRICS_FILE = 'metrics.json'
AUTO_PROGRESS_AFTER_S = 3.0      # wall time after which an automatic progress line starts
PROGRESS_EVERY_S = 2.0           # wall time between two progress lines


class ReferenceSource(Protocol):
    """What the loop needs from the governor: one CoarseStep per coarse step."""

    def step(self) -> CoarseStep:
        """Return the committed step for the next coarse step k."""


class CoarseController(Protocol):
    """What the loop needs from the MPC (dualstage_mpc.mpc.DualAxisMpc)."""

    def solve(self, x0: np.ndarray, horizon: CoarseHorizon) -> Any:
        """Return the result(s) for both axes; see _torques_of."""


@dataclass
class RunResult:
    """The trajectory, the metrics dict (DESIGN keys) and how the run ended."""

    trajectory: Trajectory
    metrics: dict[str, Any]
    events: list[GovernorEvent] = field(default_factory=list)
    finished: bool = False
    stalled: bool = False
    wall_time_s: float = 0.0
    # the fine loop's arrival plans (DualFineController.plan_counts): ticks planned, ticks
    # whose clip no plan avoided, linear programs solved
    arrival_plans: dict[str, int] = field(default_factory=dict)

    @property
    def unfinished(self) -> str:
        """Return why the run did not finish ('' if it did)."""
        if self.finished:
            return ''
        return 'the run did not finish' + (' (governor STALLED)' if self.stalled
                                           else ' (sim.max_run_time_s)')

    def save(self, out_dir: str | Path) -> Path:
        """Write trajectory.npz and metrics.json into out_dir (created); return the folder."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.trajectory.save(out / TRAJECTORY_FILE)
        (out / METRICS_FILE).write_text(metrics_json(self.metrics) + '\n')
        return out


def metrics_json(metrics: dict[str, Any]) -> str:
    """Return the metrics as indented JSON (null for a missing value)."""
    return json.dumps(metrics, indent=2)


def _mpc_solved(result: Any) -> bool:
    """Return True if the torque of an MPC result comes from a fresh, verified plan."""
    solved = getattr(result, 'solved', None)
    if solved is not None:
        return bool(solved)
    return getattr(result.status, 'name', str(result.status)).upper() == 'SOLVED'


def _torques_of(result: Any) -> tuple[np.ndarray, list[bool], np.ndarray, np.ndarray]:
    """Return (torques (2,), solved flags, iterations (2,), solve times (2,)) of both axes."""
    results = list(result)
    return (np.array([float(r.u_nm) for r in results]), [_mpc_solved(r) for r in results],
            np.array([int(r.iterations) for r in results]),
            np.array([float(r.solve_time_s) for r in results]))


def default_governor(scenario: Scenario, pattern: Pattern) -> ReferenceSource:
    """Return the scenario's Governor (dualstage_governor.governor)."""
    from dualstage_governor.governor import Governor
    return Governor(scenario.plant, scenario.governor, pattern)


def default_mpc(scenario: Scenario) -> CoarseController:
    """Return the scenario's DualAxisMpc (dualstage_mpc.mpc)."""
    from dualstage_mpc.mpc import DualAxisMpc
    return DualAxisMpc(scenario.plant.coarse, scenario.plant.timing, scenario.mpc)


class _Progress:
    """A progress line on stderr: forced, automatic (after a few seconds) or off."""

    def __init__(self, progress: bool | None | Callable[[str], None]) -> None:
        self._sink: Callable[[str], None] | None
        if callable(progress):
            self._sink, self._after = progress, 0.0
        elif progress is False:
            self._sink, self._after = None, math.inf
        else:
            self._sink = lambda line: print(line, file=sys.stderr, flush=True)
            self._after = 0.0 if progress else AUTO_PROGRESS_AFTER_S
        self._start = time.perf_counter()
        self._last = -math.inf

    def __call__(self, text: str, final: bool = False) -> None:
        now = time.perf_counter() - self._start
        if self._sink is None or now < self._after:
            return
        if final or now - self._last >= PROGRESS_EVERY_S:
            self._last = now
            self._sink(f'simulate: {text}, wall {now:.1f} s')


def run(scenario: Scenario, pattern: Pattern,
        progress: bool | None | Callable[[str], None] = None,
        reference: ReferenceSource | None = None,
        mpc: CoarseController | None = None) -> RunResult:
    """
    Run the closed loop from rest on the first target until the governor reports FINISHED.

    The coarse stage and the beam start at rest on P(0) (fine stage centred). The run ends
    sim.settle_time_s after FINISHED, at STALLED, or at sim.max_run_time_s (unfinished).
    reference and mpc replace the scenario's Governor and DualAxisMpc (baselines, tests).
    progress: None prints a line on stderr every few seconds once a run lasts longer than
    AUTO_PROGRESS_AFTER_S of wall time, True always, False never, a callable receives lines.
    """
    plant_cfg = scenario.plant
    timing = plant_cfg.timing
    nf, ts = timing.nf, timing.ts_s
    pattern = scenario.visit_order(pattern)    # the governor's order, recorded as such
    reference = reference if reference is not None else default_governor(scenario, pattern)
    mpc = mpc if mpc is not None else default_mpc(scenario)
    fine = FineTracker(plant_cfg, scenario.fine_pid)
    plants = DualStagePlant(plant_cfg, scenario.sim.substeps)
    plants.reset(pattern.targets_m[0])
    report = _Progress(progress)
    coarse_axes = tuple(plant_cfg.coarse)
    fine_axes = tuple(plant_cfg.fine)
    cp, fp = plants.coarse, plants.fine
    record = TrajectoryBuilder()
    events: list[GovernorEvent] = []
    max_steps = scenario.sim.max_steps(ts)
    settle_steps = scenario.sim.settle_steps(ts)
    finished_at: int | None = None
    stalled = False
    wall0 = time.perf_counter()
    k = 0
    for k in range(max_steps):
        t0 = time.perf_counter()
        cs = reference.step()
        x0 = np.array([[p.pos_m, p.vel_mps] for p in cp])
        results = mpc.solve(x0, cs.horizon)
        torque, solved, iters, solve_s = _torques_of(results)
        record.add_step(
            step_k=cs.k, governor_status=int(cs.status), speed_scale=float(cs.speed_scale),
            mpc_ok=solved, mpc_iterations=iters, mpc_solve_s=solve_s,
            step_compute_s=time.perf_counter() - t0,
            stroke_bound_m=[h.stroke_bound_m for h in cs.horizon],
            ys_bar_next_m=[h.ys_bar_m[0] for h in cs.horizon])
        events.extend(cs.events)
        u0, u1 = applied_torques_nm(results, coarse_axes)
        fine.begin_period(cs.ref_vel_mps, cs.ref_acc_mps2, (u0, u1), cs.ref_pos_m,
                          cs.next_ref_pos_m, cs.next_ref_vel_mps)
        for j in range(nf):
            pos_c = (cp[0].pos_m, cp[1].pos_m)
            vel_c = (cp[0].vel_mps, cp[1].vel_mps)
            r_pos, r_vel, r_acc = cs.ref_pos_m[j], cs.ref_vel_mps[j], cs.ref_acc_mps2[j]
            cmd, acc_c = fine.tick(j, r_pos, r_vel, pos_c, vel_c, (fp[0].pos_m, fp[1].pos_m),
                                   (fp[0].vel_mps, fp[1].vel_mps))
            pos_f = (fp[0].pos_m, fp[1].pos_m)
            vel_f = (fp[0].vel_mps, fp[1].vel_mps)
            plants.advance((u0, u1), cmd)
            acc_f = fine_accelerations_mps2(fine_axes, pos_f, vel_f, cmd)
            record.add_tick(
                ref_pos_m=(r_pos[0], r_pos[1]), ref_vel_mps=(r_vel[0], r_vel[1]),
                ref_acc_mps2=(r_acc[0], r_acc[1]), coarse_pos_m=pos_c, coarse_vel_mps=vel_c,
                coarse_acc_mps2=acc_c, torque_nm=(u0, u1),
                coarse_peak_speed_mps=(cp[0].peak_speed_mps, cp[1].peak_speed_mps),
                fine_pos_m=pos_f, fine_vel_mps=vel_f, fine_acc_mps2=acc_f, fine_cmd_m=cmd,
                fine_peak_speed_mps=(fp[0].peak_speed_mps, fp[1].peak_speed_mps),
                fine_peak_acc_mps2=(fp[0].peak_abs_acc_mps2, fp[1].peak_abs_acc_mps2))
        report(f't = {(k + 1) * ts:.2f} s simulated, step {k + 1}, '
               f'status {GovernorStatus(cs.status).name}')
        if cs.status == GovernorStatus.STALLED:
            stalled = True
            break
        if finished_at is None and cs.finished:
            finished_at = k
        if finished_at is not None and k - finished_at >= settle_steps:
            break
    wall = time.perf_counter() - wall0
    traj = record.build(scenario, pattern)
    metrics = compute_metrics(traj)
    report(f'done at t = {(k + 1) * ts:.2f} s simulated, '
           f'{metrics["points_reached"]}/{metrics["points_total"]} targets', final=True)
    return RunResult(traj, metrics, events, finished=finished_at is not None,
                     stalled=stalled, wall_time_s=wall,
                     arrival_plans=fine.controller.plan_counts())
