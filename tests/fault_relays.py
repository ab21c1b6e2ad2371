"""Test transports for the fault tests: a relay node that drops, duplicates or replays."""

from __future__ import annotations

from collections import defaultdict, deque
import random
from typing import Callable

from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.ros_support import qos_for
from dualstage_msgs import msg as dmsg


def relayed_topic(relay: str, topic: str) -> str:
    """Return the topic a relay named `relay` republishes `topic` on."""
    return f'/dualstage/test/{relay}/{topic.rsplit("/", 1)[1]}'


def remap_args(relay: str, wanted: list[str]) -> list[str]:
    """Return the ROS arguments that make a node read `wanted` topics from the relay."""
    args: list[str] = []
    for topic in wanted:
        args += ['-r', f'{topic}:={relayed_topic(relay, topic)}']
    return args


class Relay(Node):
    """
    Forward each of `wanted` topics onto relayed_topic(name, topic), with faults.

    drop_share: share of messages dropped unless keep(topic, msg) says the message must pass;
    whether one is dropped is drawn from (seed, topic, step, its arrival count for that step)
    alone, so the same messages are lost whatever the order in which two topics' messages
    interleave and however many states the sim re-sends (both depend on the machine's load;
    one shared random stream made the lost horizons load-dependent); duplicate_every: every
    n-th forwarded message is sent twice; replay_every / replay_lag: every n-th forwarded message is followed by a
    copy of the one forwarded replay_lag messages before it (an out-of-order, stale stamp).
    Counts per topic: forwarded, dropped, injected (copies sent), upstream_repeats (messages
    whose step this relay had already forwarded, e.g. the sim's re-sent states).
    """

    def __init__(self, name: str, wanted: list[str], *, drop_share: float = 0.0,
                 duplicate_every: int = 0, replay_every: int = 0, replay_lag: int = 30,
                 seed: int = 1, keep: Callable[[str, object], bool] = lambda t, m: False):
        super().__init__(f'relay_{name}')
        self.seed = seed
        self.drop_share = drop_share
        self.duplicate_every = duplicate_every
        self.replay_every = replay_every
        self.replay_lag = replay_lag
        self.keep = keep
        self.counts: dict[str, dict[str, int]] = defaultdict(
            lambda: dict(forwarded=0, dropped=0, injected=0, upstream_repeats=0))
        self.dropped_steps: dict[str, list[int]] = defaultdict(list)
        self._pubs = {}
        self._seen: dict[str, set] = defaultdict(set)
        self._arrivals: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
        self._history: dict[str, deque] = {}
        for topic in wanted:
            cls = getattr(dmsg, topics.TOPIC_TYPES[topic].rsplit('/', 1)[1])
            self._pubs[topic] = self.create_publisher(cls, relayed_topic(name, topic),
                                                      qos_for(topic))
            self._history[topic] = deque(maxlen=replay_lag + 1)
            self.create_subscription(cls, topic, lambda m, t=topic: self.on_message(t, m),
                                     qos_for(topic))

    def draw(self, topic: str, step: int, arrival: int) -> float:
        """Return the uniform [0, 1) draw of the arrival-th copy of `step` on `topic`."""
        return random.Random(f'{self.seed}/{topic}/{step}/{arrival}').random()

    def on_message(self, topic: str, msg) -> None:
        c = self.counts[topic]
        step = int(msg.step)
        repeat = step in self._seen[topic]
        arrival = self._arrivals[topic][step]
        self._arrivals[topic][step] += 1
        if self.drop_share and not self.keep(topic, msg) and \
                self.draw(topic, step, arrival) < self.drop_share:
            c['dropped'] += 1
            self.dropped_steps[topic].append(step)
            return
        pub = self._pubs[topic]
        pub.publish(msg)
        self._seen[topic].add(step)
        c['forwarded'] += 1
        if repeat:
            c['upstream_repeats'] += 1
        history = self._history[topic]
        history.append(msg)
        n = c['forwarded']
        if self.duplicate_every and n % self.duplicate_every == 0:
            pub.publish(msg)
            c['injected'] += 1
        if self.replay_every and n % self.replay_every == 0 and len(history) > self.replay_lag:
            pub.publish(history[0])
            c['injected'] += 1
