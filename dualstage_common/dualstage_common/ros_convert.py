"""Conversions between the cores' data (dualstage_common.horizon) and dualstage_msgs."""

from __future__ import annotations

from typing import Iterator

from builtin_interfaces.msg import Time
import numpy as np

from dualstage_common.horizon import AxisHorizon, CoarseHorizon, CoarseStep, GovernorEvent
from dualstage_msgs.msg import CoarseReference, FineReference
from dualstage_msgs.msg import GovernorEvent as GovernorEventMsg


def stamp_of(t_ns: int) -> Time:
    """Return a builtin_interfaces/Time for t_ns nanoseconds of sim time."""
    return Time(sec=int(t_ns) // 1_000_000_000, nanosec=int(t_ns) % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def coarse_reference_msg(cs: CoarseStep, stamp: Time) -> CoarseReference:
    """Return the CoarseReference of a committed step (arrays filled from numpy)."""
    hx, hy = cs.horizon.x, cs.horizon.y
    msg = CoarseReference()
    msg.header.stamp = stamp
    msg.step = cs.k
    msg.horizon_n = hx.horizon_n
    msg.ys_bar_x_m = np.asarray(hx.ys_bar_m, dtype=float)
    msg.ys_bar_y_m = np.asarray(hy.ys_bar_m, dtype=float)
    msg.ref_max_x_m = np.asarray(hx.ref_max_m, dtype=float)
    msg.ref_min_x_m = np.asarray(hx.ref_min_m, dtype=float)
    msg.ref_max_y_m = np.asarray(hy.ref_max_m, dtype=float)
    msg.ref_min_y_m = np.asarray(hy.ref_min_m, dtype=float)
    if hx.chord_form and hy.chord_form:
        msg.ref_x_m = np.asarray(hx.ref_pos_m, dtype=float)
        msg.ref_y_m = np.asarray(hy.ref_pos_m, dtype=float)
        msg.chord_dev_x_m = np.asarray(hx.chord_dev_m, dtype=float)
        msg.chord_dev_y_m = np.asarray(hy.chord_dev_m, dtype=float)
    msg.terminal_x = np.asarray(hx.terminal, dtype=float)
    msg.terminal_y = np.asarray(hy.terminal, dtype=float)
    msg.delta_pos_m = np.array([hx.delta_pos_m, hy.delta_pos_m])
    msg.delta_vel_mps = np.array([hx.delta_vel_mps, hy.delta_vel_mps])
    msg.stroke_bound_m = np.array([hx.stroke_bound_m, hy.stroke_bound_m])
    msg.status = int(cs.status)
    msg.speed_scale = float(cs.speed_scale)
    msg.finished = bool(cs.finished)
    return msg


def coarse_horizon_of(msg: CoarseReference) -> CoarseHorizon:
    """Return the CoarseHorizon a CoarseReference carries."""
    chord = len(msg.ref_x_m) > 0 or len(msg.chord_dev_x_m) > 0   # empty: an old recording

    def axis(i: int, ys_bar, ref_max, ref_min, terminal, ref, dev) -> AxisHorizon:
        return AxisHorizon(
            ys_bar_m=np.asarray(ys_bar, dtype=float), ref_max_m=np.asarray(ref_max, dtype=float),
            ref_min_m=np.asarray(ref_min, dtype=float),
            terminal=np.asarray(terminal, dtype=float),
            delta_pos_m=float(msg.delta_pos_m[i]), delta_vel_mps=float(msg.delta_vel_mps[i]),
            stroke_bound_m=float(msg.stroke_bound_m[i]),
            ref_pos_m=np.asarray(ref, dtype=float) if chord else None,
            chord_dev_m=np.asarray(dev, dtype=float) if chord else None)
    return CoarseHorizon(
        k=int(msg.step),
        x=axis(0, msg.ys_bar_x_m, msg.ref_max_x_m, msg.ref_min_x_m, msg.terminal_x,
               msg.ref_x_m, msg.chord_dev_x_m),
        y=axis(1, msg.ys_bar_y_m, msg.ref_max_y_m, msg.ref_min_y_m, msg.terminal_y,
               msg.ref_y_m, msg.chord_dev_y_m))


def fine_reference_msgs(cs: CoarseStep, nf: int, tf_ns: int) -> Iterator[FineReference]:
    """Yield the Nf FineReference samples of the coarse period cs.k, stamped i Tf."""
    for j in range(nf):
        i = cs.k * nf + j
        msg = FineReference()
        msg.header.stamp = stamp_of(i * tf_ns)
        msg.step = i
        msg.coarse_step = cs.k
        msg.position_m = cs.ref_pos_m[j]
        msg.velocity_mps = cs.ref_vel_mps[j]
        msg.acceleration_mps2 = cs.ref_acc_mps2[j]
        msg.ref_max_m = cs.ref_max_m
        msg.ref_min_m = cs.ref_min_m
        yield msg


def governor_event_msg(ev: GovernorEvent, stamp: Time) -> GovernorEventMsg:
    """Return the GovernorEvent message of a core event."""
    msg = GovernorEventMsg()
    msg.header.stamp = stamp
    msg.step = int(ev.step)
    msg.kind = int(ev.kind)
    msg.target_index = int(ev.target_index)
    msg.speed_scale = float(ev.speed_scale)
    msg.cause = ev.cause
    return msg
