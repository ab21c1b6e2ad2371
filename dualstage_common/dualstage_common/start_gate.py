"""
The graph's start gate (ROS-free): which nodes must listen before a stream may start.

Lockstep runs lose nothing, and /dualstage topics are volatile: a sample published before its
subscriber is matched is gone. So the sim publishes tick 0 only once sim.start_nodes (the first
sim.start_subscribers of them) subscribe to /dualstage/state, and the governor answers the
state of tick 0 only once those of the same nodes that consume its outputs (the mpc its
coarse horizon, the fine node its samples, the recorder both) are matched with its
publishers: the sim seeing a node does not mean the governor does (DDS discovery is pairwise).
"""

from __future__ import annotations

from typing import Sequence

from dualstage_common import topics

DEFAULT_START_NODES = 'governor,mpc,fine,recorder'
DEFAULT_START_SUBSCRIBERS = 3   # the controllers; bringup passes 4 (the recorder too)

# topic -> the graph's nodes that subscribe to it (node names as bringup starts them)
SUBSCRIBER_NODES: dict[str, tuple[str, ...]] = {
    topics.STATE: ('governor', 'mpc', 'fine', 'recorder'),
    topics.REF: ('fine', 'sim', 'recorder'),   # the sim: the arrivals pair ref with the beam
    topics.COARSE_REF: ('mpc', 'sim', 'recorder'),
    topics.COARSE_CMD: ('sim', 'fine', 'recorder'),
    topics.FINE_CMD: ('sim', 'recorder'),
    topics.EVENTS: ('sim', 'recorder'),
    topics.ARRIVALS: ('recorder',),     # the sim's start gate waits for it (target 0: tick 0)
}


def listed_nodes(text: str) -> tuple[str, ...]:
    """Return the names of a comma-separated list (empty for an empty string)."""
    return tuple(n.strip() for n in text.split(',')) if text else ()


def start_node_names(text: str, count: int) -> tuple[str, ...]:
    """Return the first `count` names of sim.start_nodes: the nodes the run waits for."""
    return listed_nodes(text)[:count]


def required_subscribers(topic: str, start_nodes: Sequence[str]) -> tuple[str, ...]:
    """Return the start nodes that subscribe to `topic` (SUBSCRIBER_NODES), in order."""
    consumers = SUBSCRIBER_NODES.get(topic, ())
    return tuple(n for n in start_nodes if n.rsplit('/', 1)[-1] in consumers)


def missing_start_nodes(required: Sequence[str], subscriber_nodes: Sequence[str],
                        matched_count: int) -> list[str]:
    """
    Return the required nodes not yet ready to receive a topic (empty: start).

    subscriber_nodes are the node names of the topic's discovered subscriptions (a name with
    a '/' is compared with the fully qualified name, else with the base name), matched_count
    the subscriptions the publisher is matched with. Every required node must be among the
    subscribers, and the publisher must be matched with at least as many subscriptions as the
    required nodes hold: an extra subscriber (a plotting tool) never stands in for one of
    them. If not yet matched, all required nodes count as missing.
    """
    base = [n.rsplit('/', 1)[-1] for n in subscriber_nodes]
    missing, held = [], 0
    for name in required:
        pool = subscriber_nodes if '/' in name else base
        count = sum(1 for n in pool if n == name)
        if count == 0:
            missing.append(name)
        held += count
    if not missing and matched_count < held:
        return list(required)
    return missing
