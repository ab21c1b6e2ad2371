"""Recorder node: writes every /dualstage/* topic to one MCAP recording (ros2 profile, cdr)."""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import json
import os
from pathlib import Path
import signal
import struct
import sys
import time
from typing import Callable, Dict, Optional, Sequence

from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import no_qos_events, qos_for
from dualstage_common.run_scope import cdr_run_id, validate_run_id
from dualstage_bag.bag_writer import BagWriteError, BagWriter, write_text_atomic
from dualstage_bag.msg_definitions import full_definition
from dualstage_bag.qos_profiles import QosProfile
from dualstage_bag.status_file import write_status_file
from dualstage_bag.step_gaps import message_step, StepGaps

# Wall time between two forced chunk flushes, and the period of the timer that forces them
# when no message arrives: a chunk is closed at most FLUSH_PERIOD_S + TIMER_PERIOD_S = 0.5 s
# after its first message, so a SIGKILL loses at most the last 0.5 s of traffic.
FLUSH_PERIOD_S = 0.4
TIMER_PERIOD_S = 0.1
# Subscription queue depth: at least the topic's depth (topics.QOS_DEPTH). The recorder is not
# in the control loop, so a deeper reader queue only absorbs its own scheduling hiccups: 10,000
# messages are 10 s of a 1 kHz topic (2.5 s of a replay at 4x) that the recorder may fall
# behind by without losing one (1,000 lost 1,313 of 9,240 messages of a 4x replay with both
# cores busy; the memory is taken only as messages queue). The bag records the QoS the
# publishers offer (topics.QOS_DEPTH), which is what replay uses.
DEFAULT_QUEUE_DEPTH = 10_000
DEFAULT_GRACE_S = 1.0
# On a stop (signal, end of run): keep taking what the subscriptions still hold until none
# has come for DRAIN_QUIET_S (at most DRAIN_MAX_S), so that what arrived before the stop is
# recorded, not left in the middleware's queues. A stop by a write error does not drain:
# nothing more can be written, and a publisher that never stops would hold it DRAIN_MAX_S.
DRAIN_QUIET_S = 0.2
DRAIN_MAX_S = 10.0
COUNTS_SUFFIX = '.counts.json'
# --status FILE: a small JSON the recorder replaces (atomically) every STATUS_PERIOD_S while
# anything changed: ready, publishers matched per topic, messages per topic, the run's sim
# time (last /dualstage/state stamp), targets reached, the end event, a write failure. bringup
# reads it instead of the recorder's log lines. It is padded to whole blocks so that it can
# still be updated on a full disk (dualstage_bag.status_file).
STATUS_PERIOD_S = 0.25
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
# A write to the recording failed (disk full, I/O error): the recording stopped at the first
# failed write, the bag was closed with what was durable (README "What bad input gets").
EXIT_WRITE_FAILED = 3
EXIT_LOST = 4             # the recording is complete and closed, but messages were lost

# The subscriptions have no QoS event handlers (message_lost, rclpy's default
# incompatible-QoS one): taking a subscription event in rmw_fastrtps 8.4 (Jazzy) locks the
# event's mutex, then the DataReader's, while Fast DDS's receive thread delivers a sample
# loss holding the DataReader's mutex and then takes the event's: an AB-BA deadlock
# (gdb: main thread in RMWSubscriptionEvent::take_event -> DataReaderImpl::
# get_sample_lost_status, dds.shm thread in on_sample_lost -> update_sample_lost; fixed
# upstream in ros2/rmw_fastrtps#890). Under a flood with losses it froze the recorder in 2 of
# 31 runs, using no CPU, with no way out but SIGKILL (issue 14). Losses are counted from the
# steps instead (below).
#
# Lost-message detection (step_gaps.StepGaps): every dualstage message carries a `step`.
# These publishers publish every step in both modes (the sim's state at every tick, the
# governor's ref samples and coarse_ref steps), so a step missing between two received ones
# is a lost message. The commands answer every state in lockstep only (in realtime the fine
# node computes only the newest state): their gaps are lost messages only with
# --check-commands (lockstep runs), else they are reported as skipped steps. Events carry
# the coarse step of their occasion and are not consecutive; arrivals carry no step (one
# per target, at ticks far apart): neither is gap-checked. Messages of another run
# (foreign) are not counted.
CONSECUTIVE_TOPICS = (topics.STATE, topics.REF, topics.COARSE_REF)
COMMAND_TOPICS = (topics.COARSE_CMD, topics.FINE_CMD)
STEPPED_TOPICS = CONSECUTIVE_TOPICS + COMMAND_TOPICS

# Files of the run stored in the MCAP (attachments; rosbag2 ignores them, `report` reads them
# to rebuild the scenario): --params FILE -> params.yaml, --pattern FILE -> pattern.csv.
PARAMS_ATTACHMENT = 'params.yaml'
PATTERN_ATTACHMENT = 'pattern.csv'
ATTACHMENT_MEDIA_TYPES = {'.yaml': 'application/yaml', '.csv': 'text/csv'}

# GovernorEvent kinds that end a run (dualstage_common.horizon.EventKind).
KIND_TARGET_REACHED = 2
KIND_FINISHED = 3
KIND_STALLED = 4
KIND_ABORTED = 6          # published by the sim after a safe stop
END_KIND_NAMES = {KIND_FINISHED: 'FINISHED', KIND_STALLED: 'STALLED', KIND_ABORTED: 'ABORTED'}

# CDR layout of the start of every dualstage message (its first field is std_msgs/Header):
#   bytes 0-1  encapsulation id (big endian): 0x0000 CDR_BE, 0x0001 CDR_LE (XCDR1, what
#              Fast DDS writes for ROS types), 0x0006/0x0007 PLAIN_CDR2 BE/LE
#   bytes 2-3  encapsulation options (ignored)
#   bytes 4-7  header.stamp.sec      int32   (4-aligned relative to byte 4, so no padding)
#   bytes 8-11 header.stamp.nanosec  uint32
_LITTLE_ENDIAN_IDS = (0x0001, 0x0007)
_BIG_ENDIAN_IDS = (0x0000, 0x0006)
_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')


def header_stamp_ns(data: bytes) -> Optional[int]:
    """
    Return header.stamp [ns] of a CDR-serialized message whose first field is a Header.

    Reads only the 12 bytes described above; returns None when the encapsulation is unknown,
    the buffer is too short, or the stamp is negative or has nanosec >= 1e9.
    """
    if len(data) < 12:
        return None
    encapsulation = (data[0] << 8) | data[1]
    if encapsulation in _LITTLE_ENDIAN_IDS:
        sec, nanosec = _STAMP_LE.unpack_from(data, 4)
    elif encapsulation in _BIG_ENDIAN_IDS:
        sec, nanosec = _STAMP_BE.unpack_from(data, 4)
    else:
        return None
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


def message_class(type_name: str):
    """Return the message class for 'pkg/msg/Type'."""
    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def offered_qos(qos: QoSProfile) -> QosProfile:
    """Return the bag's offered_qos_profiles entry for an rclpy QoS profile."""
    return QosProfile(history=int(qos.history), depth=int(qos.depth),
                      reliability=int(qos.reliability), durability=int(qos.durability))


def counts_path(out: os.PathLike | str) -> Path:
    """Return the counts JSON beside a recording: 'out/run' -> 'out/run.counts.json'."""
    out = Path(out)
    stem = out.name[:-len('.mcap')] if out.name.endswith('.mcap') else out.name
    return out.with_name(stem + COUNTS_SUFFIX)


class RecorderNode(Node):
    """
    Record every /dualstage topic (serialized, as received) to one BagWriter recording.

    log_time = publish_time = the header stamp of each message (its sim time). If a stamp
    cannot be read (header_stamp_ns returns None; counted as stamp_fallbacks), the last stamp
    read on any topic, or before any, the node clock (sim time under use_sim_time): log times
    stay in the sim-time domain without subscribing to /clock. Chunks are flushed on a
    wall-clock (steady) timer, so that a killed recorder leaves a readable file.

    Lost messages: the steps of each topic in STEPPED_TOPICS are tracked (StepGaps); a step
    missing between two received ones of a topic in `checked_topics` (CONSECUTIVE_TOPICS,
    plus COMMAND_TOPICS with check_commands) counts as lost. The middleware's message_lost
    event is not used (see the AB-BA deadlock above). close() reports the losses per topic;
    main() exits EXIT_LOST.
    `monotonic` is the wall clock of the grace period (a test passes its own).
    """

    def __init__(self, out: Optional[str] = None, *, stop_on_finished: bool = False,
                 grace_s: float = DEFAULT_GRACE_S, queue_depth: int = DEFAULT_QUEUE_DEPTH,
                 flush_period_s: float = FLUSH_PERIOD_S, compression: str = 'auto',
                 attachments: Optional[Dict[str, str]] = None,
                 announce: bool = False, run_id: Optional[str] = None,
                 status_file: Optional[str] = None, end_note: Optional[str] = None,
                 check_commands: bool = False,
                 monotonic: Callable[[], float] = time.monotonic, **kwargs):
        super().__init__('recorder', **kwargs)
        self.declare_parameter('output', 'out/run', ParameterDescriptor(
            description='recording to write: a bag directory (DIR/DIR_0.mcap + metadata.yaml) '
            'or a single file ending in .mcap; --out overrides it', read_only=True))
        self.out = Path(out if out is not None else self.get_parameter('output').value)
        if not grace_s >= 0:
            raise ValueError(f'grace_s must be >= 0, got {grace_s}')
        if queue_depth < 1:
            raise ValueError(f'queue_depth must be >= 1, got {queue_depth}')
        self.stop_on_finished = bool(stop_on_finished)
        self.run_id = validate_run_id(run_id) if run_id is not None else None
        self.foreign: Dict[str, int] = {topic: 0 for topic in topics.TOPIC_TYPES}
        self.status_file = Path(status_file) if status_file else None
        self.end_note = Path(end_note) if end_note else None
        self.end_event: Optional[Dict[str, object]] = None
        self.targets_reached = 0
        self.last_state_ns: Optional[int] = None
        self.newest_ns: Optional[int] = None     # the latest log time written, any topic
        self._status_dirty = True
        self._status_at = 0.0
        self._status_n = -1                         # messages received at the last write
        self.grace_s = float(grace_s)
        self.announce = bool(announce)
        self.received: Dict[str, int] = {topic: 0 for topic in topics.TOPIC_TYPES}
        self.write_errors: Dict[str, int] = {topic: 0 for topic in topics.TOPIC_TYPES}
        self.stamp_fallbacks: Dict[str, int] = {topic: 0 for topic in topics.TOPIC_TYPES}
        self.steps: Dict[str, StepGaps] = {topic: StepGaps() for topic in STEPPED_TOPICS}
        self.checked_topics = CONSECUTIVE_TOPICS + (COMMAND_TOPICS if check_commands else ())
        self.finished_kind: Optional[int] = None
        self._monotonic = monotonic
        self._finished_at: Optional[float] = None
        self._started = monotonic()
        self._matched: Dict[str, int] = {topic: 0 for topic in topics.TOPIC_TYPES}
        self._counts: Optional[Dict[str, int]] = None
        self._last_stamp: Optional[int] = None
        self.write_failure: Optional[BagWriteError] = None
        self.stop_reason: Optional[str] = None  # why main() stopped recording (status file)
        self.counts_written = True  # False once the counts JSON could not be written
        self.writer = BagWriter(self.out, flush_period_s=flush_period_s,
                                compression=compression,
                                custom_data={'recorder': 'dualstage_bag recorder'})
        self._write = self.writer.write
        for name, source in (attachments or {}).items():
            # written before any chunk: a killed recording keeps them too
            self.writer.add_attachment(name, Path(source).read_bytes(),
                                       media_type=ATTACHMENT_MEDIA_TYPES.get(
                                           Path(name).suffix, 'text/plain'))
        self.subs = []
        for topic, type_name in topics.TOPIC_TYPES.items():
            qos = qos_for(topic)
            self.writer.add_topic(topic, type_name, qos=offered_qos(qos),
                                  definition=full_definition(type_name))
            sub_qos = qos_for(topic)
            sub_qos.depth = max(int(qos.depth), int(queue_depth))
            # no QoS event handler at all, not even rclpy's default ones (the deadlock above)
            self.subs.append(self.create_subscription(
                message_class(type_name), topic, self._make_callback(topic), sub_qos,
                raw=True, event_callbacks=no_qos_events()))
        # Wall-clock timers: under use_sim_time a ROS-time timer stops with /clock.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.flush_timer = self.create_timer(TIMER_PERIOD_S, self._on_timer, clock=steady)
        self._write_status()
        if self.announce:
            print(f'recorder: recording to {self.writer.mcap_path}', flush=True)
            print('recorder: ready', flush=True)

    # -- callbacks --------------------------------------------------------------------------
    def _make_callback(self, topic: str):
        received = self.received
        write = self._write
        clock_now = self.get_clock().now
        is_events = topic == topics.EVENTS
        steps = self.steps[topic].add if topic in self.steps else None
        is_state = topic == topics.STATE
        run_id = self.run_id

        def on_message(data: bytes) -> None:
            if run_id is not None and cdr_run_id(data) != run_id:
                self.foreign[topic] += 1   # another graph on this domain: not this run's bag
                return
            received[topic] += 1
            if steps is not None:
                steps(message_step(data))
            stamp = header_stamp_ns(data)
            if stamp is None:
                self.stamp_fallbacks[topic] += 1
                stamp = self._last_stamp if self._last_stamp is not None else max(
                    0, clock_now().nanoseconds)
            else:
                self._last_stamp = stamp
            if self.write_failure is not None:
                self.write_errors[topic] += 1
                return
            try:
                write(topic, data, stamp)
            except BagWriteError as exc:
                self.write_errors[topic] += 1
                self._on_write_failed(exc)
                return
            except (ValueError, KeyError, OSError) as exc:
                self.write_errors[topic] += 1
                self.get_logger().error(f'{topic}: message not written: {exc}')
                return
            if self.newest_ns is None or stamp > self.newest_ns:
                self.newest_ns = stamp
            if is_state:
                self.last_state_ns = stamp
            if is_events:
                self._on_event(data)

        return on_message

    def _on_event(self, data: bytes) -> None:
        self._status_dirty = True
        try:
            event = deserialize_message(data, message_class(topics.TOPIC_TYPES[topics.EVENTS]))
        except Exception as exc:  # noqa: BLE001 - a bad event must not stop the recording
            self.get_logger().warning(f'cannot decode a GovernorEvent: {exc}')
            return
        if event.kind == KIND_TARGET_REACHED:
            self.targets_reached += 1
        if self.finished_kind is not None:
            return
        if event.kind in END_KIND_NAMES:
            self.finished_kind = int(event.kind)
            self._finished_at = self._monotonic()
            name = END_KIND_NAMES[event.kind]
            self.end_event = {
                'kind': name, 'step': int(event.step), 'cause': event.cause,
                'sim_time_s': event.header.stamp.sec + event.header.stamp.nanosec * 1e-9}
            if self.announce:
                print(f'recorder: run {name} at sim time '
                      f'{event.header.stamp.sec + event.header.stamp.nanosec * 1e-9:.6f} s',
                      flush=True)

    def _on_write_failed(self, exc: BagWriteError) -> None:
        """
        Stop at the first write error: one error line; main() closes the bag and exits 3.

        The status file says so at once: the writer has cut the bag back to its last
        complete chunk, which freed room for it; closing the bag may take that room again.
        """
        if self.write_failure is not None:
            return
        self.write_failure = exc
        self.get_logger().error(f'recording stopped: {exc}')
        self._write_status(force=True)

    def _on_timer(self) -> None:
        if not self.writer.closed:
            try:
                self.writer.maybe_flush()
            except BagWriteError as exc:
                self._on_write_failed(exc)
        for topic, sub in zip(topics.TOPIC_TYPES, self.subs):
            count = sub.get_publisher_count()
            if count != self._matched[topic]:
                self._matched[topic] = count
                self._status_dirty = True
                if self.announce:
                    print(f'recorder: matched {topic} ({count} publishers)', flush=True)
        now = time.monotonic()
        if now - self._status_at >= STATUS_PERIOD_S:
            self._status_at = now
            self._write_status()

    def status(self) -> Dict[str, object]:
        """Return what the status file says (see STATUS_PERIOD_S)."""
        return {
            'ready': True,
            'run_id': self.run_id,
            'matched': dict(self._matched),
            'received': dict(self.received),
            'foreign': dict(self.foreign),
            'sim_time_s': None if self.last_state_ns is None else self.last_state_ns * 1e-9,
            'targets_reached': self.targets_reached,
            'end': self.end_event,
            'write_failure': None if self.write_failure is None else str(self.write_failure),
            'stop': self.stop_reason,
            'closed': self._counts is not None,
        }

    def _write_status(self, force: bool = False) -> None:
        """Replace the status file if anything changed (every call when forced)."""
        if self.status_file is None:
            return
        received = sum(self.received.values())
        if not (force or self._status_dirty or received != self._status_n):
            return
        self._status_n = received
        self._status_dirty = False
        try:
            write_status_file(self.status_file, json.dumps(self.status()))
        except OSError as exc:
            self.get_logger().warning(f'cannot write {self.status_file}: {exc}')

    def write_end_note(self) -> Optional[str]:
        """
        If bringup left an end note (the sim died without an end event), record it as ABORTED.

        The note (JSON: cause, optional step) is written by bringup before it stops the
        recorder; the event goes into the bag only, never onto the topic, stamped 1 ns after
        the newest message recorded (the governor stamps its events a period ahead of the
        state), so that it is the bag's last message. Return the cause written, or None.
        """
        if self.end_note is None or self.finished_kind is not None or \
                not self.end_note.is_file() or self.write_failure is not None:
            return None
        try:
            note = json.loads(self.end_note.read_text(encoding='utf-8'))
            cause = str(note['cause'])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self.get_logger().warning(f'unreadable end note {self.end_note}: {exc}')
            return None
        event_type = message_class(topics.TOPIC_TYPES[topics.EVENTS])
        event = event_type()
        stamp_ns = 0 if self.newest_ns is None else self.newest_ns + 1
        event.header.stamp.sec, event.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        event.run_id = self.run_id or ''
        event.step = int(note.get('step', 0))
        event.kind = KIND_ABORTED
        event.target_index = -1
        event.speed_scale = 0.0
        event.cause = cause
        data = serialize_message(event)
        self.received[topics.EVENTS] += 1
        try:
            self._write(topics.EVENTS, data, stamp_ns)
        except (OSError, ValueError) as exc:
            self.write_errors[topics.EVENTS] += 1
            self.get_logger().error(f'end note not written: {exc}')
            return None
        self._on_event(data)
        return cause

    # -- state ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Return True once --stop-on-finished applies: the end event plus the grace period."""
        return (self.stop_on_finished and self._finished_at is not None
                and self._monotonic() - self._finished_at >= self.grace_s)

    def lost_messages(self, topic: str) -> int:
        """Return the messages of `topic` known lost: its missing steps (checked topics)."""
        return self.steps[topic].missing if topic in self.checked_topics else 0

    def close(self) -> Dict[str, object]:
        """
        Close the recording (summary, footer) once; write and return the counts report.

        If the writer cannot close it (disk full), the report says complete: false and the
        error; the bag is then one for `reindex` (bringup runs it).
        """
        close_error = None
        if self._counts is None:
            self.flush_timer.cancel()
            self.write_end_note()
            try:
                self._counts = self.writer.close()
            except BagWriteError as exc:
                self._on_write_failed(exc)
                self._counts = self.writer.durable_counts
        written = self._counts
        rows = {}
        for topic in topics.TOPIC_TYPES:
            row = {
                'received': self.received[topic],
                'written': written.get(topic, 0),
                'lost': self.lost_messages(topic),
                'write_errors': self.write_errors[topic],
                'stamp_fallbacks': self.stamp_fallbacks[topic],
                'foreign': self.foreign[topic],
            }
            if topic in self.steps:
                row['steps_checked'] = topic in self.checked_topics
                row['steps'] = self.steps[topic].report()
            rows[topic] = row
        lost_total = sum(row['lost'] for row in rows.values())
        report = {
            'bag': str(self.out),
            'mcap': str(self.writer.mcap_path),
            'complete': self.writer.complete,
            'write_error': None if self.write_failure is None else str(self.write_failure),
            'run_id': self.run_id,
            'finished': END_KIND_NAMES.get(self.finished_kind),
            'end': self.end_event,
            'wall_time_s': round(self._monotonic() - self._started, 3),
            'received_total': sum(self.received.values()),
            'written_total': sum(written.values()),
            'lost_total': lost_total,
            'lossless': lost_total == 0,
            'topics': rows,
        }
        path = counts_path(self.out)
        try:
            write_text_atomic(path, json.dumps(report, indent=2) + '\n')
        except OSError as exc:
            self.get_logger().warning(f'counts not written: {BagWriteError(path, exc)}')
            self.counts_written = False
        self._write_status(force=True)
        return report


def write_failure_note(writer: BagWriter) -> str:
    """Return the line that says what a recording stopped by a write error holds."""
    kept = sum(writer.durable_counts.values())
    if writer.complete:
        return (f'recorder: {writer.mcap_path} is closed with the {kept} messages of its '
                f'complete chunks (exit {EXIT_WRITE_FAILED}: write error)')
    return (f'recorder: {writer.mcap_path} holds {kept} messages in complete chunks but no '
            f'summary (no space for it): `ros2 run dualstage_bag reindex {writer.mcap_path}` '
            f'completes it once there is space (exit {EXIT_WRITE_FAILED}: write error)')


def format_counts(report: Dict[str, object]) -> str:
    """Return the per-topic received/written/lost table printed at the end of a recording."""
    rows = [f'{"topic":<24} {"received":>9} {"written":>9} {"lost":>7}']
    for topic, row in report['topics'].items():
        rows.append(f'{topic:<24} {row["received"]:>9} {row["written"]:>9} {row["lost"]:>7}')
    rows.append(f'{"total":<24} {report["received_total"]:>9} {report["written_total"]:>9} '
                f'{report["lost_total"]:>7}')
    return '\n'.join(rows)


def format_losses(report: Dict[str, object]) -> Optional[str]:
    """Return the line that names every topic with lost messages, or None if none was lost."""
    parts = []
    for topic, row in report['topics'].items():
        if not row['lost']:
            continue
        ranges = row.get('steps', {}).get('missing_ranges', [])
        where = ', '.join(f'{a}' if a == b else f'{a}-{b}' for a, b in ranges[:5])
        more = ', ...' if len(ranges) > 5 else ''
        parts.append(f'{topic}: {row["lost"]}' + (f' (steps {where}{more})' if where else ''))
    if not parts:
        return None
    return (f'recorder: LOST {report["lost_total"]} messages: ' + '; '.join(parts)
            + ' (the recording is complete for what arrived)')


def build_parser() -> argparse.ArgumentParser:
    """Return the recorder command line."""
    parser = make_parser('recorder', __doc__)
    parser.add_argument('--out', default=None,
                        help='recording to write: a bag directory DIR (DIR/DIR_0.mcap and '
                        'metadata.yaml), or FILE.mcap (default: parameter output, out/run)')
    parser.add_argument('--stop-on-finished', action='store_true',
                        help='exit once a GovernorEvent FINISHED, STALLED or ABORTED is '
                        'recorded and the grace period has passed')
    parser.add_argument('--grace', type=float, default=DEFAULT_GRACE_S, metavar='S',
                        help='wall seconds to keep recording after the end event '
                        '(default: %(default)s)')
    parser.add_argument('--queue-depth', type=int, default=DEFAULT_QUEUE_DEPTH, metavar='N',
                        help='subscription queue depth per topic, at least the QoS depth of '
                        'the topic (default: %(default)s)')
    parser.add_argument('--params', default=None, metavar='FILE',
                        help=f'params YAML of the run, stored in the MCAP as attachment '
                        f'{PARAMS_ATTACHMENT} (for report)')
    parser.add_argument('--pattern', default=None, metavar='FILE',
                        help=f'pattern CSV of the run, stored as attachment {PATTERN_ATTACHMENT}')
    parser.add_argument('--run-id', default=None, metavar='ID',
                        help='record only the messages of this run (their run_id field); '
                        'others are counted as foreign (default: record every run)')
    parser.add_argument('--status', default=None, metavar='FILE',
                        help=f'keep a small status JSON there, replaced every '
                        f'{STATUS_PERIOD_S} s (ready, matched, counts, sim time, end event)')
    parser.add_argument('--end-note', default=None, metavar='FILE',
                        help='at the end, if this JSON file exists ({"cause": ...}) and no end '
                        'event was recorded, record an ABORTED event with that cause')
    parser.add_argument('--compression', choices=('auto', 'zstd', 'lz4', 'none'),
                        default='auto', help='MCAP chunk compression (default: %(default)s)')
    parser.add_argument('--check-commands', action='store_true',
                        help='also count missing steps of coarse_cmd and fine_cmd as lost '
                        '(lockstep runs, where every state is answered)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help='rclpy executor: the experimental EventsExecutor (about 3x less '
                        'CPU per message, measured) or the SingleThreadedExecutor '
                        '(default: %(default)s)')
    return parser


def _attachments(options: argparse.Namespace) -> Dict[str, str]:
    files = {PARAMS_ATTACHMENT: options.params, PATTERN_ATTACHMENT: options.pattern}
    return {name: path for name, path in files.items() if path}


def make_executor(kind: str, context):
    """Return a SingleThreadedExecutor ('single') or rclpy's EventsExecutor ('events')."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def drain(executor, node: RecorderNode, quiet_s: float = DRAIN_QUIET_S,
          max_s: float = DRAIN_MAX_S) -> int:
    """
    Spin until no message came for quiet_s (at most max_s); return how many came.

    A write error ends it at once: what still comes could not be written.
    """
    before = total = sum(node.received.values())
    end = time.monotonic() + max_s
    quiet_since = time.monotonic()
    while time.monotonic() < end and node.write_failure is None:
        executor.spin_once(timeout_sec=quiet_s / 4)
        now_total = sum(node.received.values())
        if now_total != total:
            total = now_total
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            break
    return total - before


def main(args: Sequence[str] | None = None) -> int:
    """
    Run the recorder until SIGINT/SIGTERM (or the end of the run with --stop-on-finished).

    Exit status: EXIT_OK, EXIT_USAGE, EXIT_ERROR, or EXIT_LOST when the closed recording
    misses messages (format_losses names them; counts.json has them per topic).

    rclpy's own signal handlers are off: the first SIGINT or SIGTERM only sets a flag, the spin
    loop (0.1 s wake-ups) then closes the recording, prints and writes the counts, and exits 0.
    The first failed write to the bag (disk full) ends the loop the same way, without the
    drain, and the status is EXIT_WRITE_FAILED (3). SIGUSR1 prints every thread's Python
    stack to stderr (faulthandler), for a recorder that seems stuck.
    """
    options, ros_argv = parse_args(build_parser(), args)
    stop = {'signal': None}

    def on_signal(signum, _frame):
        stop['signal'] = signum

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    from rclpy.signals import SignalHandlerOptions
    from rclpy.context import Context
    context = Context()
    rclpy.init(args=ros_argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    status = EXIT_OK
    try:
        try:
            node = RecorderNode(options.out, stop_on_finished=options.stop_on_finished,
                                grace_s=options.grace, queue_depth=options.queue_depth,
                                compression=options.compression, announce=True,
                                attachments=_attachments(options), run_id=options.run_id,
                                status_file=options.status, end_note=options.end_note,
                                check_commands=options.check_commands, context=context)
        except BagWriteError as exc:
            print(f'recorder: error: {exc}', file=sys.stderr, flush=True)
            return EXIT_WRITE_FAILED
        except (ValueError, FileExistsError, OSError, LookupError) as exc:
            print(f'recorder: error: {exc}', file=sys.stderr, flush=True)
            return EXIT_USAGE
        executor = make_executor(options.executor, context)
        executor.add_node(node)
        while (stop['signal'] is None and not node.done and node.write_failure is None
               and context.ok()):
            executor.spin_once(timeout_sec=TIMER_PERIOD_S)
        reason = ('end of run' if node.done else
                  'write error' if node.write_failure is not None else
                  f'signal {signal.Signals(stop["signal"]).name}' if stop['signal'] else
                  'ROS shutdown')
        node.stop_reason = reason
        print(f'recorder: stopping ({reason})', flush=True)
        if context.ok() and node.write_failure is None:
            drain(executor, node)
    except Exception as exc:  # noqa: BLE001 - report, then still close the recording
        print(f'recorder: error: {type(exc).__name__}: {exc}', file=sys.stderr, flush=True)
        status = EXIT_ERROR
    finally:
        if node is not None:
            report = node.close()
            if not report['complete'] and node.write_failure is None:
                status = EXIT_ERROR
                print('recorder: error: the recording is incomplete; `reindex` makes it '
                      'readable', file=sys.stderr, flush=True)
            print(format_counts(report), flush=True)
            losses = format_losses(report)
            if losses is not None:
                print(losses, file=sys.stderr, flush=True)
                if status == EXIT_OK:
                    status = EXIT_LOST
            print(f'recorder: wrote {node.writer.mcap_path}' + (
                f' and {counts_path(node.out)}' if node.counts_written else ''), flush=True)
            if node.write_failure is not None:
                status = EXIT_WRITE_FAILED
                print(write_failure_note(node.writer), flush=True)
            if executor is not None:
                executor.remove_node(node)
                executor.shutdown()
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        faulthandler.unregister(signal.SIGUSR1)
    return status


if __name__ == '__main__':
    raise SystemExit(main())
