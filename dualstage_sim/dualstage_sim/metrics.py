"""
Run metrics (the JSON keys of DESIGN "Metrics") of a Trajectory (dualstage_sim.trajectory).

Definitions (fine tick i, axis a; a ratio above 1 is a violated limit; every ratio is the
largest over both axes):
- Every limit ratio (RATIO_KEYS) is judged on the plant's own trajectory, inside ticks
  included (DESIGN "Metrics"):
  max_fine_stroke_ratio = max |y_f| / d_max,f, max_fine_speed_ratio = max |y_f'| / v_max,f,
  max_fine_accel_ratio = max |y_f''| / a_max,f, max_coarse_stroke_ratio = max |y_s| / d_max,s,
  max_coarse_speed_ratio = max |y_s'| / v_max,s, max_coarse_torque_ratio = max |u_s| /
  u_max,s (u_s the torque the plant was given). The speeds and accelerations are the plants'
  per-tick peaks over their substeps (fine_peak_*, coarse_peak_speed_mps). A position between
  two ticks leaves the chord of its two tick values by at most max |y''| Tf^2 / 8 over the
  tick, so the position peak of a tick is bounded by max(|y(i)|, |y(i+1)|) + peak |y''| Tf^2
  / 8 (the coarse acceleration (L u - b y') / J decays monotonically inside a tick under a held
  torque, so its tick-start value is its peak; the fine one is the substep peak).
- The figures of the fine stage's target y_f_bar = ref - y_s (eq. 1), which is what Problem 1
  constrains, stay under their own names (TARGET_RATIO_KEYS, not limits of the stage):
  target_fine_stroke_ratio = max |ref - y_s| / d_max,f, target_fine_speed_ratio =
  max |ref' - y_s'| / v_max,f, target_fine_accel_ratio = max |ref'' - y_s''| / a_max,f (y_s''
  of eq. 3 under the held torque). How well the fine stage follows its target is
  max_beam_error_m.
- max_beam_error_m = max over ticks of the Euclidean norm of ref - (y_s + y_f).
- Arrival of target j: ref reaches P(j) at rest, generally between two ticks. Its tick is the
  one nearest to P(j) (max-norm) in the first run of ticks, after the arrival of target j-1,
  that lie within a_ref Tf^2 / 2 of P(j) (how far a ref at rest on P(j) moves in one tick;
  a_ref is the largest |ref''| recorded). Target 0 is arrived at t = 0 (the run starts on it).
- points_reached: targets arrived at whose beam error |P(j) - (y_s + y_f)| (Euclidean) at the
  arrival tick is <= target_tol_m (dualstage_sim.arrivals, the per-target record).
- inspection_time_s: from the run start t = 0 (the ref rests N_fir Tf on P(0) first), the
  first tick at or after the last target's arrival at which the beam is within target_tol_m
  of that target (where ref rests), plus its dwell; null if the ref never arrived at every
  target or the beam never settled.
- mpc_infeasible_steps: coarse steps at which any axis' MPC status was not a solved status;
  slowdown_steps / fallback_steps: steps the governor committed slowed / on its fallback.
- mpc_solve_ms_mean, mpc_solve_ms_p99: per coarse step, the solve times of both axes added.
- deadline_misses: coarse steps whose governor + MPC compute time exceeded Ts (offline: what
  a realtime run would have missed on this machine).
- coarse_peak_speed_mps: the largest per-axis |y_s'| (the quantity v_max,s limits).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from dualstage_sim.arrivals import arrivals_of_trajectory, REF_AT_TARGET_M
from dualstage_sim.trajectory import Trajectory

METRIC_KEYS = (
    'inspection_time_s', 'points_total', 'points_reached', 'max_fine_stroke_ratio',
    'max_coarse_torque_ratio', 'max_coarse_speed_ratio', 'max_coarse_stroke_ratio',
    'max_fine_speed_ratio', 'max_fine_accel_ratio', 'max_beam_error_m',
    'mpc_infeasible_steps', 'slowdown_steps', 'fallback_steps', 'mpc_solve_ms_mean',
    'mpc_solve_ms_p99', 'deadline_misses', 'coarse_peak_speed_mps',
    'target_fine_stroke_ratio', 'target_fine_speed_ratio', 'target_fine_accel_ratio')
# The limits of the physical stages, judged on the plants' trajectories (a ratio above 1 is a
# violated limit): what every gate (simulate's exit status, benches, tests) checks.
RATIO_KEYS = ('max_fine_stroke_ratio', 'max_coarse_torque_ratio', 'max_coarse_speed_ratio',
              'max_coarse_stroke_ratio', 'max_fine_speed_ratio', 'max_fine_accel_ratio')
# The same figures of the fine target ref - y_s (eq. 1): what the governor constrains.
TARGET_RATIO_KEYS = ('target_fine_stroke_ratio', 'target_fine_speed_ratio',
                     'target_fine_accel_ratio')


def target_arrivals(ref_pos_m: np.ndarray, ref_acc_mps2: np.ndarray, targets_m: np.ndarray,
                    tf_s: float) -> np.ndarray:
    """Return the arrival tick of each target in visit order (-1 once one is never reached)."""
    n = ref_pos_m.shape[0]
    arrivals = np.full(len(targets_m), -1, dtype=int)
    if n == 0:
        return arrivals
    arrivals[0] = 0
    a_ref = float(np.max(np.abs(ref_acc_mps2))) if ref_acc_mps2.size else 0.0
    band = 0.5 * a_ref * tf_s ** 2 + REF_AT_TARGET_M
    start = 0
    for j in range(1, len(targets_m)):
        dist = np.max(np.abs(ref_pos_m[start:] - targets_m[j]), axis=1)
        inside = np.flatnonzero(dist <= band)
        if inside.size == 0:
            break
        first = int(inside[0])
        outside = np.flatnonzero(dist[first:] > band)
        last = first + (int(outside[0]) if outside.size else dist.size - first)
        start += first + int(np.argmin(dist[first:last]))
        arrivals[j] = start
    return arrivals


def _max_ratio(values: np.ndarray, limits: np.ndarray) -> float:
    if values.size == 0:
        return 0.0
    return float(np.max(np.abs(values) / np.asarray(limits)[None, :]))


def position_peaks_m(pos_m: np.ndarray, peak_acc_mps2: np.ndarray,
                     tf_s: float) -> np.ndarray:
    """
    Return a bound on each tick's largest |position| [m] inside the tick, (n, 2).

    pos_m (n, 2) holds the positions at the tick starts; the end of tick i is the start of
    i + 1 (the last tick: its start). Between its ends a position leaves its chord by at most
    max |y''| Tf^2 / 8, with peak_acc_mps2 (n, 2) that tick's peak |y''|.
    """
    pos = np.abs(np.asarray(pos_m, dtype=float))
    if pos.size == 0:
        return pos
    ends = np.vstack([pos[1:], pos[-1:]])
    return np.maximum(pos, ends) + np.abs(np.asarray(peak_acc_mps2)) * tf_s ** 2 / 8.0


def compute_metrics(traj: Mapping[str, Any]) -> dict[str, Any]:
    """Return the metrics dict (keys METRIC_KEYS, JSON-ready) of a closed-loop trajectory."""
    t = np.asarray(traj.t_s)
    ref = np.asarray(traj.ref_pos_m)
    ys = np.asarray(traj.coarse_pos_m)
    beam = ys + np.asarray(traj.fine_pos_m)
    targets = np.asarray(traj.targets_m)
    dwell = np.asarray(traj.dwell_s)
    tol = float(traj.target_tol_m)
    beam_err = np.linalg.norm(ref - beam, axis=1) if t.size else np.zeros(0)

    tf = float(traj['tf_s'])
    arrived = arrivals_of_trajectory(traj) if t.size else []
    reached = sum(a.reached for a in arrived)
    inspection = None
    last = arrived[-1].tick if len(arrived) == len(targets) and arrived else -1
    if last >= 0:
        settled = np.flatnonzero(np.linalg.norm(beam[last:] - targets[-1], axis=1) <= tol)
        if settled.size:
            inspection = float(t[last + settled[0]] + dwell[-1])

    solve_ms = 1e3 * np.sum(np.atleast_2d(np.asarray(traj.mpc_solve_s)), axis=1) \
        if np.size(traj.mpc_solve_s) else np.zeros(1)
    status_ok = np.asarray(traj.mpc_ok, dtype=bool)
    gov = np.asarray(traj.governor_status)
    compute = np.asarray(traj.step_compute_s)
    coarse_vel_peak = np.asarray(traj.coarse_peak_speed_mps)
    metrics = {
        'inspection_time_s': inspection,
        'points_total': int(len(targets)),
        'points_reached': int(reached),
        'max_fine_stroke_ratio': _max_ratio(
            position_peaks_m(traj['fine_pos_m'], traj['fine_peak_acc_mps2'], tf),
            traj['fine_stroke_m']),
        'max_coarse_torque_ratio': _max_ratio(np.asarray(traj['torque_nm']),
                                              traj['coarse_u_max_nm']),
        'max_coarse_speed_ratio': _max_ratio(coarse_vel_peak, traj['coarse_v_max_mps']),
        'max_coarse_stroke_ratio': _max_ratio(
            position_peaks_m(ys, traj['coarse_acc_mps2'], tf), traj['coarse_stroke_m']),
        'max_fine_speed_ratio': _max_ratio(np.asarray(traj['fine_peak_speed_mps']),
                                           traj['fine_v_max_mps']),
        'max_fine_accel_ratio': _max_ratio(np.asarray(traj['fine_peak_acc_mps2']),
                                           traj['fine_a_max_mps2']),
        'max_beam_error_m': float(beam_err.max()) if beam_err.size else 0.0,
        'mpc_infeasible_steps': int(np.count_nonzero(~status_ok.all(axis=-1)))
        if status_ok.size else 0,
        'slowdown_steps': int(np.count_nonzero(gov == int(traj.status_slowed))),
        'fallback_steps': int(np.count_nonzero(gov == int(traj.status_fallback))),
        'mpc_solve_ms_mean': float(np.mean(solve_ms)),
        'mpc_solve_ms_p99': float(np.percentile(solve_ms, 99)),
        'deadline_misses': int(np.count_nonzero(compute > float(traj.ts_s))),
        'coarse_peak_speed_mps': float(coarse_vel_peak.max()) if coarse_vel_peak.size
        else 0.0,
        'target_fine_stroke_ratio': _max_ratio(ref - ys, traj['fine_stroke_m']),
        'target_fine_speed_ratio': _max_ratio(
            np.asarray(traj['ref_vel_mps']) - np.asarray(traj['coarse_vel_mps']),
            traj['fine_v_max_mps']),
        'target_fine_accel_ratio': _max_ratio(
            np.asarray(traj['ref_acc_mps2']) - np.asarray(traj['coarse_acc_mps2']),
            traj['fine_a_max_mps2']),
    }
    for key, value in metrics.items():
        if isinstance(value, float) and not math.isfinite(value):
            metrics[key] = None
    return metrics


def beam_error_at_arrivals(traj: Trajectory) -> np.ndarray:
    """Return |ref - (y_s + y_f)| [m] at each target's arrival tick (nan if never arrived)."""
    ref = np.asarray(traj.ref_pos_m)
    beam = np.asarray(traj.coarse_pos_m) + np.asarray(traj.fine_pos_m)
    arrivals = target_arrivals(ref, np.asarray(traj.ref_acc_mps2),
                               np.asarray(traj.targets_m), float(traj.tf_s))
    out = np.full(arrivals.shape, np.nan)
    ok = arrivals >= 0
    out[ok] = np.linalg.norm(ref[arrivals[ok]] - beam[arrivals[ok]], axis=1)
    return out


def fine_plant_peak_ratios(traj: Trajectory) -> tuple[float, float]:
    """Return the fine plant's own peak |y_f'| / v_max,f and |y_f''| / a_max,f (substeps)."""
    return (_max_ratio(np.asarray(traj['fine_peak_speed_mps']), traj['fine_v_max_mps']),
            _max_ratio(np.asarray(traj['fine_peak_acc_mps2']), traj['fine_a_max_mps2']))


def plant_peaks_inside_ticks(plant: Any, traj: Mapping[str, Any],
                             substeps: int) -> dict[str, np.ndarray]:
    """
    Return the plants' per-tick peaks re-simulated inside each tick, (n, 2) each.

    From each tick's start state and the inputs held over it (torque_nm, fine_cmd_m), the exact
    ZOH plants (dualstage_sim.plants) sample the motion at `substeps` instants: what a
    recording (states at the ticks only) needs so that its limit ratios are the plants' own
    inside ticks, as `simulate`'s are. Keys: coarse_peak_speed_mps, fine_peak_speed_mps,
    fine_peak_acc_mps2. plant: the run's PlantConfig.
    """
    from dualstage_sim.plants import CoarsePlant, FinePlant
    tf = plant.timing.tf_s
    coarse = [CoarsePlant(c, tf, substeps) for c in plant.coarse]
    fine = [FinePlant(f, tf, substeps) for f in plant.fine]
    cp, cv = np.asarray(traj['coarse_pos_m']), np.asarray(traj['coarse_vel_mps'])
    fp, fv = np.asarray(traj['fine_pos_m']), np.asarray(traj['fine_vel_mps'])
    torque, cmd = np.asarray(traj['torque_nm']), np.asarray(traj['fine_cmd_m'])
    n = cp.shape[0]
    out = {k: np.zeros((n, 2)) for k in ('coarse_peak_speed_mps', 'fine_peak_speed_mps',
                                         'fine_peak_acc_mps2')}
    for i in range(n):
        for a in range(2):
            coarse[a].reset(cp[i, a], cv[i, a])
            coarse[a].advance(torque[i, a])
            fine[a].reset(fp[i, a], fv[i, a])
            fine[a].advance(cmd[i, a])
            out['coarse_peak_speed_mps'][i, a] = coarse[a].peak_speed_mps
            out['fine_peak_speed_mps'][i, a] = fine[a].peak_speed_mps
            out['fine_peak_acc_mps2'][i, a] = fine[a].peak_abs_acc_mps2
    return out


def visit_lines(traj: Trajectory) -> list[str]:
    """
    Return lines naming the visiting order and any target not reached by its file index.

    Targets are named by their index in the pattern file (Trajectory.visit_order), whatever
    order governor.visit_order chose; an order other than the file's is listed in full.
    """
    order = np.asarray(traj.visit_order)
    lines = []
    if not np.array_equal(order, np.arange(order.size)):
        lines.append('visit order (pattern file index of each target visited): '
                     + ' '.join(str(int(i)) for i in order))
    err = beam_error_at_arrivals(traj)
    missed = [int(order[j]) for j in np.flatnonzero(~(err <= float(traj.target_tol_m)))]
    if missed:
        lines.append('targets not reached (pattern file index): '
                     + ' '.join(str(i) for i in missed))
    return lines
