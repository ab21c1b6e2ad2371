"""Topic names and message types of the dualstage graph (ROS-free constants)."""

NAMESPACE = '/dualstage'

CLOCK = '/clock'
REF = NAMESPACE + '/ref'
COARSE_REF = NAMESPACE + '/coarse_ref'
COARSE_CMD = NAMESPACE + '/coarse_cmd'
FINE_CMD = NAMESPACE + '/fine_cmd'
STATE = NAMESPACE + '/state'
EVENTS = NAMESPACE + '/events'
ARRIVALS = NAMESPACE + '/arrivals'

# topic -> message type (ROS 2 name as used in MCAP schemas: pkg/msg/Type)
TOPIC_TYPES = {
    REF: 'dualstage_msgs/msg/FineReference',
    COARSE_REF: 'dualstage_msgs/msg/CoarseReference',
    COARSE_CMD: 'dualstage_msgs/msg/CoarseCommand',
    FINE_CMD: 'dualstage_msgs/msg/FineCommand',
    STATE: 'dualstage_msgs/msg/StageState',
    EVENTS: 'dualstage_msgs/msg/GovernorEvent',
    ARRIVALS: 'dualstage_msgs/msg/TargetArrival',
}

# KEEP_LAST depth per topic. Control loop rule: a subscriber must never lose a sample it waits
# for in lockstep, and must not act on a stale one in realtime. /ref may come in bursts of one
# coarse period (Nf samples), so its depth holds several periods; events are rare but each one
# counts. The 1 kHz topics (/state, /fine_cmd) hold 0.1 s: a subscriber that falls behind
# that much (a loaded host, a replay) loses nothing, and every consumer drops stale samples
# itself (by step), so a deep queue never makes a node act on an old one. The 40 Hz topics
# carry one sample per coarse step and are consumed before the next. /arrivals carries one
# message per target, each a trigger that must not be lost: it comes one at a time, but a late
# burst of ref samples (or the end of a run) settles several at once, so it holds 100
# targets. Every topic is volatile (ros_support.qos_for): a sample published before its
# subscriber is matched is gone, so the sim's start gate waits for the recorder on /state
# and /arrivals (target 0 arrives at tick 0) and bringup for it on the controllers' topics.
QOS_DEPTH = {
    REF: 200,
    COARSE_REF: 10,
    COARSE_CMD: 10,
    FINE_CMD: 100,
    STATE: 100,
    EVENTS: 100,
    ARRIVALS: 100,
}

