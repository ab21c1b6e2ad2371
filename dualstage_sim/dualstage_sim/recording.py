"""
A run's trajectory from its messages (a recording or a live graph): the Trajectory that
closed_loop records offline (dualstage_sim.trajectory).

Messages are decoded dualstage_msgs objects (rclpy's, or mcap_ros2's from an MCAP file: the
fields are the same). The recording samples every quantity at the fine ticks; the offline
run also knows the motion inside a tick (plant substeps). From messages, the per-tick peaks
are therefore the sampled magnitudes (`Trajectory.with_sampled_peaks` gives an offline
trajectory the same definition, so both can be compared number for number).
"""

from __future__ import annotations

from typing import Any, Iterable

from dualstage_common import topics
from dualstage_common.pattern import Pattern
from dualstage_common import fine_model
from dualstage_common.coarse_model import coarse_acceleration_mps2
from dualstage_sim.arrivals import TargetArrival
from dualstage_sim.scenario import Scenario
from dualstage_sim.trajectory import fine_accelerations_mps2, Trajectory, TrajectoryBuilder

MPC_SOLVED = 0   # CoarseCommand.STATUS_SOLVED


def _by_step(msgs: Iterable[Any]) -> dict[int, Any]:
    """Index messages by their step field; the first message of a step wins."""
    out: dict[int, Any] = {}
    for m in msgs:
        out.setdefault(int(m.step), m)
    return out


def trajectory_from_messages(scenario: Scenario, pattern: Pattern,
                             messages: Iterable[tuple[str, Any]]) -> Trajectory:
    """
    Return the Trajectory (as closed_loop.run records) of a run's (topic, message) pairs.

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
    record = TrajectoryBuilder()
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
            if c is None:   # the command never arrived: the previous torque was held
                mpc_ok, iters, solve_s, compute_s = (False, False), (0, 0), (0.0, 0.0), 0.0
            else:
                mpc_ok = (c.status_x == MPC_SOLVED, c.status_y == MPC_SOLVED)
                iters = (int(c.iterations_x), int(c.iterations_y))
                solve_s, compute_s = (float(c.solve_time_s), 0.0), float(c.solve_time_s)
            record.add_step(step_k=k, governor_status=int(cr.status),
                            speed_scale=float(cr.speed_scale), mpc_ok=mpc_ok,
                            mpc_iterations=iters, mpc_solve_s=solve_s,
                            step_compute_s=compute_s,
                            stroke_bound_m=[float(v) for v in cr.stroke_bound_m],
                            ys_bar_next_m=[float(cr.ys_bar_x_m[0]), float(cr.ys_bar_y_m[0])])
        pos_c = (s.coarse_pos_x_m, s.coarse_pos_y_m)
        vel_c = (s.coarse_vel_x_mps, s.coarse_vel_y_mps)
        pos_f = (s.fine_pos_x_m, s.fine_pos_y_m)
        vel_f = (s.fine_vel_x_mps, s.fine_vel_y_mps)
        acc_c = tuple(coarse_acceleration_mps2(a, v, u)
                      for a, v, u in zip(coarse_axes, vel_c, torque))
        acc_f = fine_accelerations_mps2(fine_axes, pos_f, vel_f, cmd)
        record.add_tick(
            ref_pos_m=tuple(r.position_m), ref_vel_mps=tuple(r.velocity_mps),
            ref_acc_mps2=tuple(r.acceleration_mps2), coarse_pos_m=pos_c, coarse_vel_mps=vel_c,
            coarse_acc_mps2=acc_c, torque_nm=torque,
            coarse_peak_speed_mps=tuple(abs(v) for v in vel_c), fine_pos_m=pos_f,
            fine_vel_mps=vel_f, fine_acc_mps2=acc_f, fine_cmd_m=cmd,
            fine_peak_speed_mps=tuple(abs(v) for v in vel_f),
            fine_peak_acc_mps2=tuple(abs(a) for a in acc_f))
        i += 1
    record.keep_steps(i // nf, nf)     # whole coarse periods only, as the offline loop does
    return record.build(scenario, pattern)


def arrivals_from_messages(messages: Iterable[tuple[str, Any]]) -> list[TargetArrival] | None:
    """
    Return the arrivals a run published on /dualstage/arrivals, in visit order.

    None if there is no such message (a recording made before the topic existed). A second
    message of a visit index (a replayed or duplicated one) is left out.
    """
    out: dict[int, TargetArrival] = {}
    for topic, m in messages:
        if topic == topics.ARRIVALS and int(m.visit_index) not in out:
            out[int(m.visit_index)] = TargetArrival(
                int(m.target_index), int(m.visit_index), int(m.tick),
                (float(m.beam_error_x_m), float(m.beam_error_y_m)), bool(m.reached))
    return [out[v] for v in sorted(out)] if out else None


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
