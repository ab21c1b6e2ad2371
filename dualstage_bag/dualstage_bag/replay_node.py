"""
Replay node: plays an MCAP recording back onto its topics with its timing.

Nothing is lost silently. Each topic is published reliably (unless recorded otherwise) from a
writer history as deep as the topic's messages in the recording (--queue-depth): a reliable
writer loses a message for a reader only when more than its depth are unacknowledged, so no
subscriber, however slow, loses a message on the writer's side. Optional flow control
(--ack-every N) also waits for the acknowledgements every N messages of a topic (each wait
can last the middleware's heartbeat period, about 3 s with Fast DDS: slow). Publishing falls
behind the schedule rather than skipping; the lag is reported at the end. What the replay
cannot vouch for is said: a topic not acknowledged within --wait-acked at the end (exit
EXIT_UNACKED), messages published with no subscriber (--wait-subscribers waits for them;
discovery is two-sided, so give the subscribers' side time with --delay), and a reader's own
queue overflowing behind acknowledged messages, which only the reader can see (the recorder
counts it from the steps).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import time
from typing import Dict, Iterator, Optional, Sequence

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import qos_for
from dualstage_bag import bag_reader
from dualstage_bag.qos_profiles import parse_offered_qos_profiles

DEFAULT_CLOCK_HZ = 40.0  # as `ros2 bag play --clock`
CLOCK_QOS_DEPTH = 10
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_UNACKED = 3           # played, but some reliable subscriber did not acknowledge
MAX_AUTO_DEPTH = 100_000   # --queue-depth 0 (auto): the topic's count, at most this
DEFAULT_ACK_EVERY = 0       # messages of a topic between two waits for acknowledgement
DEFAULT_ACK_TIMEOUT_S = 10.0  # one flow-control wait at most; then note it and go on
LATE_S = 0.1                # a message published this much after its time is late
_SLEEP_SLICE_S = 0.05  # longest uninterrupted sleep: how fast a stop request is seen


def message_class(type_name: str):
    """Return the message class for 'pkg/msg/Type' (its interface package must be built)."""
    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def rclpy_qos(text: str, topic: str, min_depth: int = 1) -> QoSProfile:
    """
    Return the QoS to publish `topic` with: the first recorded offered profile.

    Falls back to the project's QoS (dualstage_common.topics) for a /dualstage topic, else
    KEEP_LAST(10) reliable volatile. System-default or unknown policies are left to rmw.
    A KEEP_LAST depth below min_depth is raised to it (a deeper writer history is compatible
    with every reader and keeps what a slow reader has not acknowledged yet).
    """
    qos = _recorded_qos(text, topic)
    if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < min_depth:
        qos.depth = int(min_depth)
    return qos


def _recorded_qos(text: str, topic: str) -> QoSProfile:
    try:
        profiles = parse_offered_qos_profiles(text)
    except (ValueError, KeyError, TypeError):
        profiles = []
    if not profiles:
        if topic in topics.QOS_DEPTH:
            return qos_for(topic)
        return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    p = profiles[0]
    qos = QoSProfile(
        history=HistoryPolicy(int(p.history)) if int(p.history) in (1, 2)
        else HistoryPolicy.KEEP_LAST,
        depth=max(1, int(p.depth)),
        reliability=ReliabilityPolicy(int(p.reliability)) if int(p.reliability) in (1, 2)
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy(int(p.durability)) if int(p.durability) in (1, 2)
        else DurabilityPolicy.VOLATILE,
    )
    if not p.deadline.is_infinite:
        qos.deadline = Duration(seconds=p.deadline.sec, nanoseconds=p.deadline.nsec)
    if not p.lifespan.is_infinite:
        qos.lifespan = Duration(seconds=p.lifespan.sec, nanoseconds=p.lifespan.nsec)
    if int(p.liveliness) in (1, 2, 3):
        qos.liveliness = LivelinessPolicy(int(p.liveliness))
    if not p.liveliness_lease_duration.is_infinite:
        qos.liveliness_lease_duration = Duration(
            seconds=p.liveliness_lease_duration.sec,
            nanoseconds=p.liveliness_lease_duration.nsec)
    return qos


def build_parser() -> argparse.ArgumentParser:
    """Return the replay command line."""
    parser = make_parser('replay', __doc__)
    parser.add_argument('bag', help='recording written by the recorder: bag directory or .mcap')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor, > 0 (default: 1.0)')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the recording (default: 0)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None,
                        metavar='HZ', help='also publish /clock (rosgraph_msgs/Clock) at HZ '
                        f'wall-clock rate from the recorded time (default HZ: '
                        f'{DEFAULT_CLOCK_HZ:g}, as ros2 bag play)')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wall seconds to wait before playing, e.g. for discovery '
                        '(default: 0)')
    parser.add_argument('--wait-acked', type=float, default=2.0, metavar='S',
                        help='at the end, wait up to S s for reliable subscribers to '
                        'acknowledge every message; exit 3 if one did not (default: '
                        '%(default)s)')
    parser.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                        help='before playing, wait until every played topic has at least N '
                        'subscribers (default: %(default)s, do not wait)')
    parser.add_argument('--wait-subscribers-timeout', type=float, default=30.0, metavar='S',
                        help='give up waiting for subscribers after S s, exit 1 (default: '
                        '%(default)s)')
    parser.add_argument('--queue-depth', type=int, default=0, metavar='N',
                        help='publisher history per topic, at least the recorded depth; 0: '
                        f'the topic\'s message count in the recording (at most '
                        f'{MAX_AUTO_DEPTH}), so that a slow subscriber loses nothing '
                        '(default: %(default)s)')
    parser.add_argument('--ack-every', type=int, default=DEFAULT_ACK_EVERY, metavar='N',
                        help='flow control: wait for reliable subscribers to acknowledge '
                        'every N messages of a topic (0: never; each wait may last a '
                        'heartbeat period; default: %(default)s)')
    return parser


def check_options(options: argparse.Namespace) -> None:
    """Raise ValueError for an option out of range."""
    if not options.rate > 0:
        raise ValueError(f'--rate must be > 0, got {options.rate}')
    if not options.start_offset >= 0:
        raise ValueError(f'--start-offset must be >= 0 s, got {options.start_offset}')
    if options.clock is not None and not options.clock > 0:
        raise ValueError(f'--clock HZ must be > 0, got {options.clock}')
    if not options.delay >= 0:
        raise ValueError(f'--delay must be >= 0 s, got {options.delay}')
    if options.wait_subscribers < 0:
        raise ValueError(f'--wait-subscribers must be >= 0, got {options.wait_subscribers}')
    if not options.wait_subscribers_timeout > 0:
        raise ValueError('--wait-subscribers-timeout must be > 0 s, got '
                         f'{options.wait_subscribers_timeout}')
    if options.queue_depth < 0:
        raise ValueError(f'--queue-depth must be >= 0, got {options.queue_depth}')
    if options.ack_every < 0 or (options.queue_depth and
                                 options.ack_every >= options.queue_depth):
        raise ValueError(f'--ack-every must be in [0, --queue-depth), got {options.ack_every}'
                         f' with --queue-depth {options.queue_depth}')


class ReplayNode(Node):
    """
    Republish the serialized messages of a recording, timed like `ros2 bag play`.

    Publishers use each topic's recorded offered QoS and publish the CDR bytes as recorded
    (rclpy's Publisher.publish takes `bytes`); the timing is bag_reader.replay_schedule's.
    """

    def __init__(self, options: argparse.Namespace, **kwargs):
        super().__init__('replay', **kwargs)
        check_options(options)
        self.options = options
        self.summary = bag_reader.bag_summary(options.bag)
        if not self.summary.complete:
            self.get_logger().warning(
                f'{self.summary.path} has no summary (killed recorder?): playing the '
                f'{self.summary.message_count} messages of its complete chunks')
        wanted = set(options.topics) if options.topics else set(self.summary.topics)
        unknown = sorted(wanted - set(self.summary.topics))
        if unknown:
            self.get_logger().warning(f'not in the recording: {", ".join(unknown)}')
        self.topics = [t for t in self.summary.topics if t in wanted]
        self.publishers_by_topic = {}
        for topic in self.topics:
            info = self.summary.topics[topic]
            try:
                cls = message_class(info.msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                raise ValueError(f'{topic}: cannot load message type {info.msgtype!r} '
                                 f'({exc}); is its interface package built and sourced?'
                                 ) from None
            depth = options.queue_depth or min(MAX_AUTO_DEPTH, self.summary.counts.get(topic, 1))
            self.publishers_by_topic[topic] = self.create_publisher(
                cls, topic, rclpy_qos(info.offered_qos_profiles, topic, depth))
        self.clock_pub = None
        if options.clock is not None:
            self.clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS_DEPTH)
        self.published: Dict[str, int] = {t: 0 for t in self.topics}
        self.unsubscribed: Dict[str, int] = {t: 0 for t in self.topics}  # sent to nobody
        self.ack_timeouts: Dict[str, int] = {t: 0 for t in self.topics}
        self.unacked: list = []          # topics not acknowledged at the end
        self.max_lag_s = 0.0             # latest publication after its scheduled time [s]
        self.late = 0                    # messages published more than LATE_S late
        self.clock_published = 0
        self.loops = 0

    def wait_for_subscribers(self, count: int, timeout_s: float,
                             stop: Optional[threading.Event] = None) -> bool:
        """Wait until every played topic has `count` subscribers; False on timeout or stop."""
        end = time.monotonic() + timeout_s
        while not all(p.get_subscription_count() >= count
                      for p in self.publishers_by_topic.values()):
            if time.monotonic() >= end or (stop is not None and stop.is_set()):
                return False
            time.sleep(0.01)
        return True

    def _publish(self, topic: str, data: bytes) -> None:
        """Publish one message; every --ack-every of the topic, wait for acknowledgement."""
        pub = self.publishers_by_topic[topic]
        if pub.get_subscription_count() == 0:
            self.unsubscribed[topic] += 1
        pub.publish(data)
        n = self.published[topic] = self.published[topic] + 1
        every = self.options.ack_every
        if every and n % every == 0:
            if not pub.wait_for_all_acked(Duration(seconds=DEFAULT_ACK_TIMEOUT_S)):
                self.ack_timeouts[topic] += 1

    def _first_log_time_ns(self) -> Optional[int]:
        for message in bag_reader.read_messages(self.options.bag):
            return message.log_time_ns
        return None

    def _publish_clock(self, stamp_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(max(0, int(stamp_ns)), 1_000_000_000)
        self.clock_pub.publish(msg)
        self.clock_published += 1

    def schedule(self) -> Iterator[bag_reader.ReplayItem]:
        """Return what play_once publishes and when (bag_reader.replay_schedule)."""
        return bag_reader.replay_schedule(
            bag_reader.read_messages(self.options.bag), rate=self.options.rate,
            start_offset_s=self.options.start_offset, topics=self.topics)

    def play_once(self, stop: threading.Event) -> bool:
        """Play the recording once; return False if stopped before the end."""
        options = self.options
        first = self._first_log_time_ns()
        if first is None:
            return True
        # sim time at playback time 0 (what /clock starts from), as replay_schedule counts
        t_ref = first + int(round(options.start_offset * 1e9))
        clock_period = 1.0 / options.clock if self.clock_pub is not None else None
        next_clock = 0.0
        schedule = self.schedule()
        start = time.monotonic()
        for item in schedule:
            while True:
                now = time.monotonic() - start
                if stop.is_set():
                    return False
                if clock_period is not None and next_clock <= now:
                    self._publish_clock(t_ref + int(now * options.rate * 1e9))
                    next_clock += clock_period
                    if next_clock < now:  # fell behind: do not burst
                        next_clock = now + clock_period
                    continue
                wait = item.wall_offset_s - now
                if clock_period is not None:
                    wait = min(wait, next_clock - now)
                if wait <= 0:
                    break
                time.sleep(min(wait, _SLEEP_SLICE_S))
            lag = time.monotonic() - start - item.wall_offset_s
            if lag > self.max_lag_s:
                self.max_lag_s = lag
            if lag > LATE_S:
                self.late += 1
            self._publish(item.topic, item.data)
        return True

    def play(self, stop: Optional[threading.Event] = None) -> bool:
        """Play (repeatedly with --loop) until the end or `stop`; return True at the end."""
        stop = stop or threading.Event()
        end = time.monotonic() + self.options.delay
        while time.monotonic() < end:
            if stop.is_set():
                return False
            time.sleep(min(_SLEEP_SLICE_S, max(0.0, end - time.monotonic())))
        while True:
            if not self.play_once(stop):
                return False
            self.loops += 1
            if not self.options.loop or stop.is_set():
                break
        self.unacked = [topic for topic, pub in self.publishers_by_topic.items()
                        if not pub.wait_for_all_acked(Duration(seconds=self.options.wait_acked))]
        return True

    def warnings(self) -> list:
        """Return one line per thing that may have cost a subscriber messages, or []."""
        lines = []
        if self.unacked:
            lines.append(f'not acknowledged by every reliable subscriber within '
                         f'--wait-acked {self.options.wait_acked:g} s: '
                         f'{", ".join(self.unacked)} (messages may be lost)')
        for topic, n in self.ack_timeouts.items():
            if n:
                lines.append(f'{topic}: {n} flow-control wait(s) of {DEFAULT_ACK_TIMEOUT_S:g} s '
                             'timed out (a subscriber not acknowledging)')
        for topic, n in self.unsubscribed.items():
            if n:
                lines.append(f'{topic}: {n} messages published with no subscriber')
        if self.late:
            lines.append(f'{self.late} messages more than {LATE_S:g} s behind the schedule '
                         f'(up to {self.max_lag_s:.3f} s): the subscribers or the machine '
                         f'could not carry --rate {self.options.rate:g}; nothing was dropped')
        return lines


def main(args: Sequence[str] | None = None) -> int:
    """
    Replay a recording; `--help` answers without starting ROS. SIGINT/SIGTERM stop it.

    Exit status: EXIT_OK; EXIT_UNACKED when a reliable subscriber did not acknowledge every
    message by the end; EXIT_ERROR when --wait-subscribers timed out; EXIT_USAGE.
    """
    options, ros_argv = parse_args(build_parser(), args)
    try:
        check_options(options)
    except ValueError as exc:
        print(f'replay: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    context = Context()
    rclpy.init(args=ros_argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = ReplayNode(options, context=context)
        if options.wait_subscribers and not node.wait_for_subscribers(
                options.wait_subscribers, options.wait_subscribers_timeout, stop):
            print(f'replay: error: fewer than {options.wait_subscribers} subscribers on some '
                  f'topic after {options.wait_subscribers_timeout:g} s: '
                  + ', '.join(f'{t} {p.get_subscription_count()}'
                              for t, p in node.publishers_by_topic.items()),
                  file=sys.stderr, flush=True)
            return EXIT_ERROR
        finished = node.play(stop)
        total = sum(node.published.values())
        print(f'replay: {"done" if finished else "stopped"}: {total} messages on '
              f'{len(node.topics)} topics, {node.loops} loop(s)'
              + (f', {node.clock_published} /clock' if node.clock_pub else '')
              + f', max lag {node.max_lag_s:.3f} s', flush=True)
        for line in node.warnings():
            print(f'replay: warning: {line}', file=sys.stderr, flush=True)
        return EXIT_UNACKED if node.unacked else EXIT_OK
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f'replay: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == '__main__':
    raise SystemExit(main())
