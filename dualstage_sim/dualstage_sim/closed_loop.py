"""
The whole closed loop without ROS: governor -> MPC -> fine PID -> plants (docs/internals.md).

Order within coarse step k: governor.step() -> mpc.solve(x_s(k Ts), horizon) -> for each of
the Nf fine ticks i = k Nf + j: fine target = ref(i) - y_s(i) (eq. 1), fine.step -> plants
advance Tf with the coarse torque held (ZOH). The same core objects as the ROS nodes.

The fine target's velocity is ref' - y_s' (measured); its acceleration is the mean ref
acceleration over the coming tick (dualstage_fine.target.tick_mean_acceleration, from the
period's samples) minus the coarse acceleration of eq. 3 under the held torque at the tick's
start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from dualstage_common.horizon import CoarseHorizon, CoarseStep, GovernorEvent, GovernorStatus
from dualstage_common.pattern import Pattern
from dualstage_fine.tracker import FineTracker
from dualstage_mpc.mpc import applied_torques_nm
from dualstage_sim.metrics import compute_metrics
from dualstage_sim.plants import DualStagePlant
from dualstage_sim.scenario import Scenario

TRAJECTORY_FILE = 'trajectory.npz'
METRICS_FILE = 'metrics.json'
AUTO_PROGRESS_AFTER_S = 3.0      # wall time after which an automatic progress line starts
PROGRESS_EVERY_S = 2.0           # wall time between two progress lines

# Per fine tick i (shape (n, 2) unless noted): the state at the start of the tick and what was
# applied during it.
TICK_CHANNELS = (
    'ref_pos_m', 'ref_vel_mps', 'ref_acc_mps2', 'coarse_pos_m', 'coarse_vel_mps',
    'coarse_acc_mps2', 'torque_nm', 'coarse_peak_speed_mps', 'fine_pos_m', 'fine_vel_mps',
    'fine_acc_mps2', 'fine_cmd_m', 'fine_peak_speed_mps', 'fine_peak_acc_mps2')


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
    """Trajectory arrays, the metrics dict (DESIGN keys) and how the run ended."""

    trajectory: dict[str, np.ndarray]
    metrics: dict[str, Any]
    events: list[GovernorEvent] = field(default_factory=list)
    finished: bool = False
    stalled: bool = False
    wall_time_s: float = 0.0

    def save(self, out_dir: str | Path) -> Path:
        """Write trajectory.npz and metrics.json into out_dir (created); return the folder."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out / TRAJECTORY_FILE, **self.trajectory)
        (out / METRICS_FILE).write_text(metrics_json(self.metrics) + '\n')
        return out


def metrics_json(metrics: dict[str, Any]) -> str:
    """Return the metrics as indented JSON (null for a missing value)."""
    return json.dumps(metrics, indent=2)


def load_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory.npz (a file, or a folder holding one) into a dict of arrays."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORY_FILE
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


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
    reference = reference if reference is not None else default_governor(scenario, pattern)
    mpc = mpc if mpc is not None else default_mpc(scenario)
    fine = FineTracker(plant_cfg, scenario.fine_pid)
    plants = DualStagePlant(plant_cfg, scenario.sim.substeps)
    plants.reset(pattern.targets_m[0])
    report = _Progress(progress)
    coarse_axes = tuple(plant_cfg.coarse)
    cp, fp = plants.coarse, plants.fine
    ticks: dict[str, list[tuple[float, float]]] = {c: [] for c in TICK_CHANNELS}
    steps: dict[str, list[Any]] = {c: [] for c in (
        'step_k', 'governor_status', 'speed_scale', 'mpc_ok', 'mpc_iterations',
        'mpc_solve_s', 'step_compute_s', 'stroke_bound_m', 'ys_bar_next_m')}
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
        steps['step_compute_s'].append(time.perf_counter() - t0)
        steps['step_k'].append(cs.k)
        steps['governor_status'].append(int(cs.status))
        steps['speed_scale'].append(float(cs.speed_scale))
        steps['mpc_ok'].append(solved)
        steps['mpc_iterations'].append(iters)
        steps['mpc_solve_s'].append(solve_s)
        steps['stroke_bound_m'].append([h.stroke_bound_m for h in cs.horizon])
        steps['ys_bar_next_m'].append([h.ys_bar_m[0] for h in cs.horizon])
        events.extend(cs.events)
        u0, u1 = applied_torques_nm(results, coarse_axes)
        fine.begin_period(cs.ref_vel_mps, cs.ref_acc_mps2, (u0, u1), cs.ref_pos_m,
                          cs.next_ref_pos_m)
        for j in range(nf):
            pos_c = (cp[0].pos_m, cp[1].pos_m)
            vel_c = (cp[0].vel_mps, cp[1].vel_mps)
            r_pos, r_vel, r_acc = cs.ref_pos_m[j], cs.ref_vel_mps[j], cs.ref_acc_mps2[j]
            cmd, acc_c = fine.tick(j, r_pos, r_vel, pos_c, vel_c, (fp[0].pos_m, fp[1].pos_m),
                                   (fp[0].vel_mps, fp[1].vel_mps))
            ticks['ref_pos_m'].append((r_pos[0], r_pos[1]))
            ticks['ref_vel_mps'].append((r_vel[0], r_vel[1]))
            ticks['ref_acc_mps2'].append((r_acc[0], r_acc[1]))
            ticks['coarse_pos_m'].append(pos_c)
            ticks['coarse_vel_mps'].append(vel_c)
            ticks['coarse_acc_mps2'].append(acc_c)
            ticks['torque_nm'].append((u0, u1))
            ticks['fine_pos_m'].append((fp[0].pos_m, fp[1].pos_m))
            ticks['fine_vel_mps'].append((fp[0].vel_mps, fp[1].vel_mps))
            ticks['fine_cmd_m'].append((cmd[0], cmd[1]))
            plants.advance((u0, u1), cmd)
            # After the advance: the acceleration at the start of the tick under the new
            # command, and the peaks over the tick.
            ticks['fine_acc_mps2'].append(tuple(
                p.axis.omega_radps ** 2 * (c - x) - 2 * p.axis.zeta * p.axis.omega_radps * v
                for p, c, x, v in zip(fp, cmd, ticks['fine_pos_m'][-1],
                                      ticks['fine_vel_mps'][-1])))
            ticks['coarse_peak_speed_mps'].append((cp[0].peak_speed_mps, cp[1].peak_speed_mps))
            ticks['fine_peak_speed_mps'].append((fp[0].peak_speed_mps, fp[1].peak_speed_mps))
            ticks['fine_peak_acc_mps2'].append((fp[0].peak_abs_acc_mps2,
                                                fp[1].peak_abs_acc_mps2))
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
    traj = assemble_trajectory(scenario, pattern, ticks, steps)
    metrics = compute_metrics(traj)
    report(f'done at t = {(k + 1) * ts:.2f} s simulated, '
           f'{metrics["points_reached"]}/{metrics["points_total"]} targets', final=True)
    return RunResult(traj, metrics, events, finished=finished_at is not None,
                     stalled=stalled, wall_time_s=wall)


def assemble_trajectory(scenario: Scenario, pattern: Pattern, ticks: dict[str, list],
                        steps: dict[str, list]) -> dict[str, np.ndarray]:
    """Return the trajectory dict: tick and step channels, limits, targets, constants."""
    plant = scenario.plant
    n = len(ticks['ref_pos_m'])
    traj: dict[str, np.ndarray] = {
        't_s': np.arange(n) * plant.timing.tf_s,
        'step_t_s': np.arange(len(steps['step_k'])) * plant.timing.ts_s,
    }
    for name, rows in ticks.items():
        traj[name] = np.array(rows, dtype=float).reshape(n, 2)
    for name, rows in steps.items():
        traj[name] = np.array(rows)
    traj['mpc_ok'] = traj['mpc_ok'].astype(bool).reshape(-1, 2)
    traj['mpc_solve_s'] = traj['mpc_solve_s'].astype(float).reshape(-1, 2)
    traj['mpc_iterations'] = traj['mpc_iterations'].astype(int).reshape(-1, 2)

    def pair(values: Sequence[float]) -> np.ndarray:
        return np.array(values, dtype=float)

    traj.update({
        'targets_m': np.asarray(pattern.targets_m, dtype=float),
        'dwell_s': np.asarray(pattern.dwell_s, dtype=float),
        'coarse_u_max_nm': pair([c.u_max_nm for c in plant.coarse]),
        'coarse_v_max_mps': pair([c.v_max_mps for c in plant.coarse]),
        'coarse_stroke_m': pair([c.stroke_m for c in plant.coarse]),
        'fine_stroke_m': pair([f.stroke_m for f in plant.fine]),
        'fine_v_max_mps': pair([f.v_max_mps for f in plant.fine]),
        'fine_a_max_mps2': pair([f.a_max_mps2 for f in plant.fine]),
        'ts_s': np.array(plant.timing.ts_s), 'tf_s': np.array(plant.timing.tf_s),
        'target_tol_m': np.array(scenario.sim.target_tol_m),
        'status_slowed': np.array(int(GovernorStatus.SLOWED)),
        'status_fallback': np.array(int(GovernorStatus.FALLBACK)),
    })
    return traj
