"""Conversions between the sim's core data (dualstage_sim.arrivals) and dualstage_msgs."""

from __future__ import annotations

from builtin_interfaces.msg import Time

from dualstage_msgs.msg import TargetArrival as TargetArrivalMsg
from dualstage_sim.arrivals import TargetArrival


def target_arrival_msg(arrival: TargetArrival, stamp: Time) -> TargetArrivalMsg:
    """
    Return the TargetArrival message of an arrival (dualstage_sim.arrivals).

    The inverse is dualstage_sim.recording.arrivals_from_messages. It lives here, not in
    dualstage_common.ros_convert, because the arrival type is the sim's and dualstage_common
    imports no other dualstage package than the messages.
    """
    msg = TargetArrivalMsg()
    msg.header.stamp = stamp
    msg.target_index = int(arrival.index)
    msg.visit_index = int(arrival.visit)
    msg.tick = int(arrival.tick)
    msg.beam_error_x_m = float(arrival.beam_error_m[0])
    msg.beam_error_y_m = float(arrival.beam_error_m[1])
    msg.reached = bool(arrival.reached)
    return msg
