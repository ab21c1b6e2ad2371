"""
A run's trajectory from its messages (a recording or a live graph), in closed_loop's channels.

Messages are decoded dualstage_msgs objects (rclpy's, or mcap_ros2's from an MCAP file: the
fields are the same). The recording samples every quantity at the fine ticks; the offline
run also knows the motion inside a tick (plant substeps). From messages, the per-tick peaks
are therefore the sampled magnitudes (`sampled_peaks` gives an offline trajectory the same
definition, so both can be compared number for number).
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from dualstage_common import topics
from dualstage_common.pattern import Pattern
from dualstage_common import fine_model
from dualstage_common.coarse_model import coarse_acceleration_mps2
from dualstage_sim.closed_loop import assemble_trajectory, TICK_CHANNELS
from dualstage_sim.scenario import Scenario

MPC_SOLVED = 0   # CoarseCommand.STATUS_SOLVED


def _by_step(msgs: Iterable[Any]) -> dict[int, Any]:
    """Index messages by their step field; the first message of a step wins."""
    out: dict[int, Any] = {}
    for m in msgs:
        out.setdefault(int(m.step), m)
    return out


def trajectory_from_messages(scenario: Scenario, pattern: Pattern,
                             messages: Iterable[tuple[str, Any]]) -> dict[str, np.ndarray]:
    """
    Return the trajectory dict (as closed_loop.run makes) of a run's (topic, message) pairs.

    Ticks run from 0 while the state of the tick and of the next one (which carries the inputs
    the plants held over the tick, in lockstep and realtime alike) and the reference sample
    are present: a recording cut short yields the whole coarse periods it holds.
    """
    plant = scenario.plant
    nf = plant.timing.nf
    grouped: dict[str, list[Any]] = {t: [] for t in topics.TOPIC_TYPES}
    for topic, msg in messages:
        if topic in grouped:
            grouped[topic].append(msg)
    states = _by_step(grouped[topics.STATE])
    refs = _by_step(grouped[topics.REF])
    coarse_cmds = _by_step(grouped[topics.COARSE_CMD])
    coarse_refs = _by_step(grouped[topics.COARSE_REF])
    ticks: dict[str, list] = {c: [] for c in TICK_CHANNELS}
    steps: dict[str, list] = {c: [] for c in (
        'step_k', 'governor_status', 'speed_scale', 'mpc_ok', 'mpc_iterations',
        'mpc_solve_s', 'step_compute_s', 'stroke_bound_m', 'ys_bar_next_m')}
    coarse_axes = tuple(plant.coarse)
    fine_axes = tuple(plant.fine)
    i = 0
    while i in states and i + 1 in states and i in refs and i // nf in coarse_refs:
        k, j = divmod(i, nf)
        s, r, after = states[i], refs[i], states[i + 1]
        torque = (float(after.applied_torque_x_nm), float(after.applied_torque_y_nm))
        cmd = (float(after.applied_fine_u_x_m), float(after.applied_fine_u_y_m))
        if j == 0:
            cr = coarse_refs[k]
            c = coarse_cmds.get(k)
            steps['step_k'].append(k)
            steps['governor_status'].append(int(cr.status))
            steps['speed_scale'].append(float(cr.speed_scale))
            if c is None:   # the command never arrived: the previous torque was held
                steps['mpc_ok'].append([False, False])
                steps['mpc_iterations'].append([0, 0])
                steps['mpc_solve_s'].append([0.0, 0.0])
                steps['step_compute_s'].append(0.0)
            else:
                steps['mpc_ok'].append([c.status_x == MPC_SOLVED, c.status_y == MPC_SOLVED])
                steps['mpc_iterations'].append([int(c.iterations_x), int(c.iterations_y)])
                steps['mpc_solve_s'].append([float(c.solve_time_s), 0.0])
                steps['step_compute_s'].append(float(c.solve_time_s))
            steps['stroke_bound_m'].append([float(v) for v in cr.stroke_bound_m])
            steps['ys_bar_next_m'].append([float(cr.ys_bar_x_m[0]), float(cr.ys_bar_y_m[0])])
        pos_c = (s.coarse_pos_x_m, s.coarse_pos_y_m)
        vel_c = (s.coarse_vel_x_mps, s.coarse_vel_y_mps)
        pos_f = (s.fine_pos_x_m, s.fine_pos_y_m)
        vel_f = (s.fine_vel_x_mps, s.fine_vel_y_mps)
        acc_c = tuple(coarse_acceleration_mps2(a, v, u)
                      for a, v, u in zip(coarse_axes, vel_c, torque))
        acc_f = tuple(fine_model.acceleration_mps2(a, p, v, u)
                      for a, p, v, u in zip(fine_axes, pos_f, vel_f, cmd))
        ticks['ref_pos_m'].append(tuple(r.position_m))
        ticks['ref_vel_mps'].append(tuple(r.velocity_mps))
        ticks['ref_acc_mps2'].append(tuple(r.acceleration_mps2))
        ticks['coarse_pos_m'].append(pos_c)
        ticks['coarse_vel_mps'].append(vel_c)
        ticks['coarse_acc_mps2'].append(acc_c)
        ticks['torque_nm'].append(torque)
        ticks['coarse_peak_speed_mps'].append(tuple(abs(v) for v in vel_c))
        ticks['fine_pos_m'].append(pos_f)
        ticks['fine_vel_mps'].append(vel_f)
        ticks['fine_acc_mps2'].append(acc_f)
        ticks['fine_cmd_m'].append(cmd)
        ticks['fine_peak_speed_mps'].append(tuple(abs(v) for v in vel_f))
        ticks['fine_peak_acc_mps2'].append(tuple(abs(a) for a in acc_f))
        i += 1
    # keep whole coarse periods only, as the offline loop does
    whole = i // nf
    for rows in ticks.values():
        del rows[whole * nf:]
    for rows in steps.values():
        del rows[whole:]
    return assemble_trajectory(scenario, pattern, ticks, steps)


def sampled_peaks(traj: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Return a copy of an offline trajectory whose per-tick peaks are the sampled values."""
    out = dict(traj)
    out['coarse_peak_speed_mps'] = np.abs(traj['coarse_vel_mps'])
    out['fine_peak_speed_mps'] = np.abs(traj['fine_vel_mps'])
    out['fine_peak_acc_mps2'] = np.abs(traj['fine_acc_mps2'])
    return out


def deadline_misses(messages: Iterable[tuple[str, Any]]) -> int:
    """Return the deadline misses the sim counted (fine + coarse), from its last state."""
    last = None
    for topic, msg in messages:
        if topic == topics.STATE and (last is None or msg.step > last.step):
            last = msg
    if last is None:
        return 0
    return int(last.deadline_misses_fine) + int(last.deadline_misses_coarse)


def state_limit_ratios(plant, messages: Iterable[tuple[str, Any]]) -> dict[str, float]:
    """
    Return the largest |quantity| / limit over every StageState of a run, safe stop included.

    Needs nothing but the states (which carry the inputs held over the tick before them), so
    it covers what `trajectory_from_messages` cannot: the ticks after the governor stopped.
    Keys: coarse_torque, coarse_speed, coarse_stroke (|y_s|), fine_stroke (|y_f|), fine_speed,
    fine_accel (eq. 6 with the held command, at the tick instants); a value above 1 is a
    violated limit.
    """
    worst = dict.fromkeys(('coarse_torque', 'coarse_speed', 'coarse_stroke', 'fine_stroke',
                           'fine_speed', 'fine_accel'), 0.0)
    for topic, s in messages:
        if topic != topics.STATE:
            continue
        for axis, c, f in ((0, 'x', 'x'), (1, 'y', 'y')):
            ca, fa = plant.coarse[axis], plant.fine[axis]
            torque = getattr(s, f'applied_torque_{c}_nm')
            vel_c = getattr(s, f'coarse_vel_{c}_mps')
            pos_c = getattr(s, f'coarse_pos_{c}_m')
            pos_f = getattr(s, f'fine_pos_{f}_m')
            vel_f = getattr(s, f'fine_vel_{f}_mps')
            u_f = getattr(s, f'applied_fine_u_{f}_m')
            acc_f = fine_model.acceleration_mps2(fa, pos_f, vel_f, u_f)
            for key, value in (('coarse_torque', abs(torque) / ca.u_max_nm),
                               ('coarse_speed', abs(vel_c) / ca.v_max_mps),
                               ('coarse_stroke', abs(pos_c) / ca.stroke_m),
                               ('fine_stroke', abs(pos_f) / fa.stroke_m),
                               ('fine_speed', abs(vel_f) / fa.v_max_mps),
                               ('fine_accel', abs(acc_f) / fa.a_max_mps2)):
                worst[key] = max(worst[key], value)
    return worst
