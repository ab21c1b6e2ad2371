"""Read dualstage/rosbag2 MCAP recordings without ROS: messages, summary, decoding, replay."""

from __future__ import annotations

from dataclasses import dataclass, field
import datetime
import logging
import os
from pathlib import Path
from typing import (Any, Dict, Iterable, Iterator, NamedTuple, Optional, Sequence, Tuple,
                    Union)

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
import yaml

from dualstage_common.input_files import (BAG_METADATA_MAX_BYTES, InputFileError,
                                          read_input_file, safe_load_no_aliases)

from .bag_writer import (BagWriter, dump_metadata_yaml, METADATA_FILE, METADATA_RECORD_KEY,
                         METADATA_RECORD_NAME, rosbag2_metadata, write_text_atomic)

_LOG = logging.getLogger(__name__)
PathLike = Union[str, os.PathLike]


class BagMessage(NamedTuple):
    """One recorded message: topic, type 'pkg/msg/Type', log time [ns], CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


class DecodedMessage(NamedTuple):
    """One recorded message decoded by mcap_ros2 (attribute access to the fields)."""

    topic: str
    msgtype: str
    log_time_ns: int
    message: Any


@dataclass
class ReadReport:
    """What a read found: complete file, or how much of a truncated one was recovered."""

    complete: bool = True
    messages: int = 0
    error: Optional[str] = None


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording, as `ros2 bag info` lists it."""

    name: str
    msgtype: str
    count: int
    serialization_format: str
    offered_qos_profiles: str


@dataclass
class BagSummary:
    """What `ros2 bag info` shows, from the summary section (or a scan of a truncated file)."""

    path: Path
    size_bytes: int
    complete: bool
    profile: str
    library: str
    ros_distro: str
    message_count: int
    start_ns: int
    end_ns: int
    chunk_count: int
    compression: Tuple[str, ...]
    topics: Dict[str, TopicInfo] = field(default_factory=dict)

    @property
    def duration_ns(self) -> int:
        """Return end - start [ns] (0 without messages)."""
        return self.end_ns - self.start_ns if self.message_count else 0

    @property
    def counts(self) -> Dict[str, int]:
        """Return the message count per topic."""
        return {name: t.count for name, t in self.topics.items()}

    @property
    def types(self) -> Dict[str, str]:
        """Return the message type per topic."""
        return {name: t.msgtype for name, t in self.topics.items()}


def resolve_mcap(path: PathLike) -> Path:
    """Return the .mcap file of a recording given as the file or its bag directory."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise FileNotFoundError(f'no recording at {path}')
    meta = path / METADATA_FILE
    if meta.is_file():
        try:
            info = safe_load_no_aliases(read_input_file(
                meta, max_bytes=BAG_METADATA_MAX_BYTES, what='bag metadata').decode('utf-8'))
            names = info['rosbag2_bagfile_information']['relative_file_paths']
            if names and (path / Path(names[0]).name).is_file():
                return path / Path(names[0]).name
        except (InputFileError, UnicodeDecodeError, KeyError, TypeError, IndexError,
                yaml.YAMLError):
            pass  # a broken metadata.yaml: look for the .mcap itself
    files = sorted(path.glob('*.mcap'))
    if len(files) != 1:
        raise FileNotFoundError(f'{path}: expected one .mcap file, found {len(files)}')
    return files[0]


def _has_summary(stream) -> bool:
    try:
        reader = make_reader(stream)
        summary = reader.get_summary()
        return summary is not None and summary.statistics is not None
    except Exception:  # noqa: BLE001 - any footer problem means "read by streaming"
        return False


def _iter_records(mcap: Path, topics: Optional[Sequence[str]], report: ReadReport,
                  ) -> Iterator[Tuple[Optional[Schema], Channel, Message]]:
    """Yield (schema, channel, message): log-time order if complete, else file order."""
    wanted = None if topics is None else set(topics)
    with open(mcap, 'rb') as stream:
        if _has_summary(stream):
            stream.seek(0)
            report.complete = True
            for schema, channel, message in make_reader(stream).iter_messages(
                    topics=wanted, log_time_order=True):
                report.messages += 1
                yield schema, channel, message
            return
        report.complete = False
        stream.seek(0)
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, Channel] = {}
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None or (wanted is not None and channel.topic not in wanted):
                        continue
                    report.messages += 1
                    yield schemas.get(channel.schema_id), channel, record
        except Exception as exc:  # noqa: BLE001 - a cut file ends in any kind of garbage
            report.error = f'{type(exc).__name__}: {exc}'
        _LOG.warning('%s has no summary (recording interrupted?): recovered %d messages '
                     'from complete chunks%s', mcap, report.messages,
                     f' ({report.error})' if report.error else '')


def attachments(path: PathLike) -> Dict[str, bytes]:
    """Return the attachments of a recording by name (read as a stream: a cut file too)."""
    found: Dict[str, bytes] = {}
    with open(resolve_mcap(path), 'rb') as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Attachment):
                    found[record.name] = bytes(record.data)
        except Exception:  # noqa: BLE001 - a cut file ends in any kind of garbage
            pass
    return found


def read_messages(path: PathLike, topics: Optional[Sequence[str]] = None, *,
                  report: Optional[ReadReport] = None) -> Iterator[BagMessage]:
    """
    Yield the messages of a recording (file or bag directory), optionally only `topics`.

    A complete file is read through its index in log-time order. A truncated one (a killed
    recorder) is read as a stream up to its last complete chunk, in file order; `report`
    (if given) then says complete=False, how many messages were recovered and the error
    that ended the scan, and a warning is logged.
    """
    report = ReadReport() if report is None else report
    for schema, channel, message in _iter_records(resolve_mcap(path), topics, report):
        yield BagMessage(channel.topic, schema.name if schema else '', message.log_time,
                         message.data)


def decode(path: PathLike, topics: Optional[Sequence[str]] = None, *,
           report: Optional[ReadReport] = None) -> Iterator[DecodedMessage]:
    """Yield the messages decoded with mcap_ros2 from the schemas stored in the file."""
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders: Dict[int, Any] = {}
    report = ReadReport() if report is None else report
    for schema, channel, message in _iter_records(resolve_mcap(path), topics, report):
        decoder = decoders.get(channel.id)
        if decoder is None:
            decoder = factory.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise ValueError(f'{channel.topic}: cannot decode {channel.message_encoding} '
                                 f'with schema {schema.name if schema else None}')
            decoders[channel.id] = decoder
        yield DecodedMessage(channel.topic, schema.name if schema else '', message.log_time,
                             decoder(message.data))


def _distro_of(metadata: Iterable[Metadata]) -> str:
    for record in metadata:
        if record.name == METADATA_RECORD_NAME and METADATA_RECORD_KEY in record.metadata:
            try:
                info = safe_load_no_aliases(record.metadata[METADATA_RECORD_KEY]) or {}
                return str(info.get('ros_distro', '') or '')
            except (yaml.YAMLError, AttributeError):
                return ''
    return ''


def bag_summary(path: PathLike) -> BagSummary:
    """Return what `ros2 bag info` shows for a recording (file or bag directory)."""
    mcap = resolve_mcap(path)
    size = mcap.stat().st_size
    with open(mcap, 'rb') as stream:
        try:
            header = make_reader(stream).get_header()
            profile, library = header.profile, header.library
        except Exception:  # noqa: BLE001 - cut inside the header record
            profile, library = '', ''
        stream.seek(0)
        if _has_summary(stream):
            stream.seek(0)
            reader = make_reader(stream)
            summary = reader.get_summary()
            stats = summary.statistics
            distro = _distro_of(reader.iter_metadata())
            topics = {}
            for channel_id, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                topics[channel.topic] = TopicInfo(
                    channel.topic, schema.name if schema else '',
                    int(stats.channel_message_counts.get(channel_id, 0)),
                    channel.message_encoding,
                    channel.metadata.get('offered_qos_profiles', ''))
            return BagSummary(
                mcap, size, True, profile, library, distro,
                stats.message_count, stats.message_start_time, stats.message_end_time,
                stats.chunk_count,
                tuple(sorted({c.compression for c in summary.chunk_indexes})), topics)
    # truncated: count what can be recovered
    report = ReadReport()
    counts: Dict[int, int] = {}
    seen: Dict[int, Tuple[Optional[Schema], Channel]] = {}
    start, end = None, 0
    for schema, channel, message in _iter_records(mcap, None, report):
        counts[channel.id] = counts.get(channel.id, 0) + 1
        seen[channel.id] = (schema, channel)
        start = message.log_time if start is None else min(start, message.log_time)
        end = max(end, message.log_time)
    topics = {
        channel.topic: TopicInfo(channel.topic, schema.name if schema else '',
                                 counts[cid], channel.message_encoding,
                                 channel.metadata.get('offered_qos_profiles', ''))
        for cid, (schema, channel) in seen.items()}
    return BagSummary(mcap, size, False, profile, library, '',
                      report.messages, start or 0, end, 0, (), topics)


def _format_time(ns: int) -> str:
    stamp = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return f'{stamp:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000:09d} ({ns / 1e9:.9f})'


def format_bag_info(summary: BagSummary) -> str:
    """Return `ros2 bag info`-style text for a summary (times in UTC)."""
    size = summary.size_bytes
    units = ['B', 'KiB', 'MiB', 'GiB']
    unit = 0
    while size >= 1024 and unit < len(units) - 1:
        size /= 1024
        unit += 1
    lines = [
        f'Files:             {summary.path.name}' + ('' if summary.complete else
                                                     '  (truncated: no summary)'),
        f'Bag size:          {size:.1f} {units[unit]}',
        'Storage id:        mcap',
        f'ROS Distro:        {summary.ros_distro or "unknown"}',
        f'Duration:          {summary.duration_ns / 1e9:.9f}s',
        f'Start:             {_format_time(summary.start_ns)}',
        f'End:               {_format_time(summary.end_ns)}',
        f'Messages:          {summary.message_count}',
    ]
    items = sorted(summary.topics.values(), key=lambda t: t.name)
    for index, topic in enumerate(items):
        head = 'Topic information: ' if index == 0 else ' ' * 19
        lines.append(f'{head}Topic: {topic.name} | Type: {topic.msgtype} | Count: {topic.count}'
                     f' | Serialization Format: {topic.serialization_format}')
    if not items:
        lines.append('Topic information: ')
    return '\n'.join(lines)


def write_metadata_yaml(path: PathLike) -> Path:
    """
    Write metadata.yaml beside a recording's .mcap (as `ros2 bag reindex` does); return it.

    Makes a single-file recording a bag directory (its parent) that rosbags reads.
    """
    mcap = resolve_mcap(path)
    summary = bag_summary(mcap)
    hashes = _channel_metadata(mcap)
    topics = [{'name': t.name, 'type': t.msgtype, 'offered_qos_profiles': t.offered_qos_profiles,
               'type_description_hash': hashes.get(t.name, {}).get('topic_type_hash', ''),
               'message_count': t.count} for t in summary.topics.values()]
    meta = rosbag2_metadata(topics, mcap.name, summary.start_ns, summary.end_ns,
                            ros_distro=summary.ros_distro or 'jazzy')
    out = mcap.parent / METADATA_FILE
    write_text_atomic(out, dump_metadata_yaml(meta))
    return out


def _channel_metadata(mcap: Path) -> Dict[str, Dict[str, str]]:
    out: Dict[str, Dict[str, str]] = {}
    for _, channel, _ in _iter_channels(mcap):
        out[channel.topic] = dict(channel.metadata)
    return out


def _iter_channels(mcap: Path) -> Iterator[Tuple[Optional[Schema], Channel, None]]:
    with open(mcap, 'rb') as stream:
        if _has_summary(stream):
            stream.seek(0)
            summary = make_reader(stream).get_summary()
            for channel in summary.channels.values():
                yield summary.schemas.get(channel.schema_id), channel, None
            return
        stream.seek(0)
        schemas: Dict[int, Schema] = {}
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    yield schemas.get(record.schema_id), record, None
        except Exception:  # noqa: BLE001 - truncated tail
            return


def repair(path: PathLike, *, keep_original: bool = True) -> ReadReport:
    """
    Rewrite a truncated recording (killed recorder) into a complete one, in place.

    Every message of the complete chunks is kept with its schema, channel metadata, log and
    publish times; the summary, Statistics and rosbag2 record are written, and in a bag
    directory metadata.yaml too. The cut original is kept as '<name>.truncated' unless
    keep_original is False. A complete recording is left untouched.
    """
    mcap = resolve_mcap(path)
    report = ReadReport()
    with open(mcap, 'rb') as stream:
        if _has_summary(stream):
            stream.seek(0)
            report.messages = make_reader(stream).get_summary().statistics.message_count
            return report
    tmp = mcap.with_name(mcap.name + '.repair.mcap')
    if tmp.exists():
        tmp.unlink()
    channels = list(_iter_channels(mcap))
    try:
        with BagWriter(tmp, flush_period_s=3600.0) as writer:
            for schema, channel, _ in channels:
                writer.add_topic(channel.topic, schema.name if schema else '',
                                 qos=channel.metadata.get('offered_qos_profiles', ''),
                                 definition=schema.data.decode('utf-8') if schema else '',
                                 type_hash=channel.metadata.get('topic_type_hash', ''))
            for _, channel, message in _iter_records(mcap, None, report):
                writer.write(channel.topic, message.data, message.log_time,
                             publish_time_ns=message.publish_time, sequence=message.sequence)
    except BaseException:
        # a full disk (BagWriteError) or anything else: the original stays as it was
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    if keep_original:
        os.replace(mcap, mcap.with_name(mcap.name + '.truncated'))
    os.replace(tmp, mcap)
    if (mcap.parent / METADATA_FILE).is_file():
        write_metadata_yaml(mcap)
    return report


@dataclass(frozen=True)
class ReplayItem:
    """One message to publish: when (wall seconds from the start of playback) and what."""

    wall_offset_s: float
    wall_delay_s: float
    topic: str
    data: bytes
    log_time_ns: int


def replay_schedule(messages: Iterable[Sequence[Any]], *, rate: float = 1.0,
                    start_offset_s: float = 0.0,
                    topics: Optional[Iterable[str]] = None) -> Iterator[ReplayItem]:
    """
    Turn recorded messages into a publishing schedule, like `ros2 bag play`.

    messages: (topic, msgtype, log_time_ns, data) in log-time order (read_messages output).
    rate: playback speed factor (2 = twice as fast). start_offset_s: skip the first seconds
    of the recording (measured from its first message, whatever the filter). topics: play only
    these. Playback time 0 is the recording's start + start_offset_s; wall_offset_s is when to
    publish relative to it (sleep until start + offset, which does not drift), wall_delay_s
    the wait after the previous item. Out-of-order times are published at once (delay 0).
    """
    if not rate > 0:
        raise ValueError(f'rate must be > 0, got {rate}')
    if not start_offset_s >= 0:
        raise ValueError(f'start_offset_s must be >= 0, got {start_offset_s}')
    wanted = None if topics is None else set(topics)
    t_ref: Optional[int] = None
    offset_ns = int(round(start_offset_s * 1e9))
    previous = 0.0
    for item in messages:
        topic, _, log_time_ns, data = item[0], item[1], int(item[2]), item[3]
        if t_ref is None:
            t_ref = log_time_ns + offset_ns
        if log_time_ns < t_ref or (wanted is not None and topic not in wanted):
            continue
        wall = max(previous, (log_time_ns - t_ref) / 1e9 / rate)
        yield ReplayItem(wall, wall - previous, topic, data, log_time_ns)
        previous = wall
