"""
MCAP recording in rosbag2's format (Jazzy, storage 'mcap', bag format version 9), ROS-free.

On-disk layout (see README "Recordings"):
- a path that does not end in '.mcap' is a bag directory, as `ros2 bag record -s mcap -o DIR`
  makes it: `DIR/DIR_0.mcap` and `DIR/metadata.yaml`. `ros2 bag info/play DIR`, rosbags
  (which needs metadata.yaml) and Foxglove (open `DIR_0.mcap`) all read it;
- a path ending in '.mcap' is that one file and nothing else (ros2 bag and Foxglove read it,
  rosbags needs `bag_reader.write_metadata_yaml` first).

The file is written under its final name from the start (no '.partial' rename): a recorder
that is killed leaves its data where the user expects it. Completed chunks are flushed to the
OS at least every `flush_period_s` and every `chunk_size` bytes, so after a SIGKILL the file
holds every message up to the last flush, readable by a reader that tolerates a missing
summary (`bag_reader.read_messages`, `mcap`'s non-seeking reader, rosbag2's
`readSummary(AllowFallbackScan)`); `bag_reader.repair` rewrites such a file into a complete
one. In the directory layout metadata.yaml is rewritten (atomically) at each flush, so it
always describes what is durable. A file is complete when it ends with the MCAP footer.

Chunks are zstd-compressed when `zstandard` is installed, else lz4, else stored: ros2 bag
(Jazzy's mcap_vendor is built with both codecs), Foxglove, mcap and rosbags read all three.
"""

from __future__ import annotations

import os
from pathlib import Path
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence, Union

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import __version__ as MCAP_VERSION
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
import yaml

from .msg_definitions import full_definition, schema_name, type_description_hash
from .qos_profiles import (check_version, LATEST_VERSION, offered_qos_profiles_list,
                           parse_offered_qos_profiles, qos_yaml, QosLike)

PROFILE = 'ros2'
STORAGE_IDENTIFIER = 'mcap'
# rosbag2 Jazzy writes 9: QoS policies by name, metadata.yaml's offered_qos_profiles a YAML
# list (8: integer enums, a YAML string). 8 is kept for writing test fixtures of old bags.
BAG_FORMAT_VERSION = LATEST_VERSION
ROS_DISTRO = 'jazzy'
LIBRARY = f'dualstage bag_writer; mcap-python {MCAP_VERSION}'
METADATA_RECORD_NAME = 'rosbag2'
METADATA_RECORD_KEY = 'serialized_metadata'
METADATA_FILE = 'metadata.yaml'
DEFAULT_CHUNK_SIZE = 256 * 1024  # bytes of uncompressed messages per chunk
DEFAULT_FLUSH_PERIOD_S = 0.5  # wall time between forced chunk flushes
_MESSAGE_RECORD_OVERHEAD = 31  # opcode, length, channel, sequence, log and publish time
_FINALIZE_CHUNK = '_Writer__finalize_chunk'  # mcap 1.x: close the open chunk now


def _pick_compression(name: str) -> CompressionType:
    if name == 'auto':
        for candidate in ('zstd', 'lz4'):
            try:
                return _pick_compression(candidate)
            except ValueError:
                continue
        return CompressionType.NONE
    if name == 'zstd':
        try:
            import zstandard  # noqa: F401
        except ImportError:
            raise ValueError('compression zstd needs the zstandard package') from None
        return CompressionType.ZSTD
    if name == 'lz4':
        try:
            import lz4.frame  # noqa: F401
        except ImportError:
            raise ValueError('compression lz4 needs the lz4 package') from None
        return CompressionType.LZ4
    if name in ('none', ''):
        return CompressionType.NONE
    raise ValueError(f"compression must be 'auto', 'zstd', 'lz4' or 'none', got {name!r}")


def _qos_field(text: object, version: int) -> object:
    """Return a topic's offered_qos_profiles for metadata: a list (9) or its YAML text (8)."""
    profiles = parse_offered_qos_profiles(str(text))
    if version >= 9:
        return offered_qos_profiles_list(profiles, version)
    return qos_yaml(profiles, version)


def rosbag2_metadata(topics: Sequence[Dict[str, object]], relative_file: str,
                     start_ns: int, end_ns: int, *, ros_distro: str = ROS_DISTRO,
                     custom_data: Optional[Dict[str, str]] = None,
                     version: int = BAG_FORMAT_VERSION) -> Dict[str, object]:
    """
    Return rosbag2's BagMetadata (bag format `version`, 9 by default) as a mapping.

    Keys in rosbag2's order. topics: dicts with name, type, offered_qos_profiles (YAML text of
    version 8 or 9), type_description_hash and message_count. This mapping is the MCAP
    'rosbag2' record's serialized_metadata and, under 'rosbag2_bagfile_information', the
    content of metadata.yaml.
    """
    check_version(version)
    count = sum(int(t['message_count']) for t in topics)
    start = int(start_ns) if count else 0
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    return {
        'version': version,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': str(t['name']),
                    'type': str(t['type']),
                    'serialization_format': MessageEncoding.CDR,
                    'offered_qos_profiles': _qos_field(t['offered_qos_profiles'], version),
                    'type_description_hash': str(t.get('type_description_hash', '')),
                },
                'message_count': int(t['message_count']),
            }
            for t in topics
        ],
        'compression_format': '',  # rosbag2 file/message compression; MCAP chunks are separate
        'compression_mode': '',
        'relative_file_paths': [relative_file],
        'files': [{
            'path': relative_file,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def dump_metadata_yaml(metadata: Dict[str, object]) -> str:
    """Return metadata.yaml text for a rosbag2_metadata() mapping."""
    return yaml.safe_dump({'rosbag2_bagfile_information': metadata}, sort_keys=False,
                          default_flow_style=False, width=1 << 16)


def write_text_atomic(path: Path, text: str, *, fsync: bool = False) -> None:
    """Write `text` to `path` through a temporary file and a rename."""
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'w', encoding='utf-8') as stream:
        stream.write(text)
        if fsync:
            stream.flush()
            os.fsync(stream.fileno())
    os.replace(tmp, path)


class _Topic:
    __slots__ = ('name', 'type_name', 'channel_id', 'qos', 'type_hash', 'count', 'durable',
                 'sequence')

    def __init__(self, name: str, type_name: str, channel_id: int, qos: str,
                 type_hash: str) -> None:
        self.name = name
        self.type_name = type_name
        self.channel_id = channel_id
        self.qos = qos
        self.type_hash = type_hash
        self.count = 0  # written (handed to the MCAP writer)
        self.durable = 0  # flushed to the OS
        self.sequence = 0


class BagWriter:
    """
    Write one rosbag2-compatible MCAP recording (optionally inside a bag directory).

    `add_topic()` each topic, then `write()` serialized CDR messages with the sample's sim
    time as log time (= publish time); `close()` writes the summary (schemas, channels,
    Statistics, chunk and metadata indexes) and the rosbag2 metadata record, and returns the
    per-topic written counts. Thread-safe. Usable as a context manager.
    """

    def __init__(self, path: Union[str, os.PathLike], *,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
                 compression: str = 'auto',
                 fsync: bool = False,
                 search_paths: Optional[Sequence[str]] = None,
                 ros_distro: str = ROS_DISTRO,
                 custom_data: Optional[Dict[str, str]] = None,
                 clock: Callable[[], float] = time.monotonic,
                 bag_format_version: int = BAG_FORMAT_VERSION) -> None:
        self.bag_format_version = check_version(bag_format_version)
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be > 0 bytes, got {chunk_size}')
        if not flush_period_s > 0:
            raise ValueError(f'flush_period_s must be > 0, got {flush_period_s}')
        path = Path(path)
        if path.suffix == '.mcap':
            self.bag_dir: Optional[Path] = None
            self.mcap_path = path
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                raise FileExistsError(f'{path} exists; refusing to overwrite a recording')
        else:
            self.bag_dir = path
            if path.exists() and (not path.is_dir() or any(path.iterdir())):
                raise FileExistsError(f'{path} exists and is not an empty directory')
            path.mkdir(parents=True, exist_ok=True)
            self.mcap_path = path / f'{path.name}_0.mcap'
        self.compression = _pick_compression(compression)
        self._chunk_size = int(chunk_size)
        self._flush_period_s = float(flush_period_s)
        self._fsync = bool(fsync)
        self._search_paths = search_paths
        self._ros_distro = ros_distro
        self._custom_data = custom_data
        self._clock = clock
        self._lock = threading.Lock()
        self._topics: Dict[str, _Topic] = {}
        self._schemas: Dict[str, int] = {}
        self._pending_bytes = 0
        self._pending_messages = 0
        self._start_ns: Optional[int] = None
        self._end_ns = 0
        self._durable_start_ns: Optional[int] = None
        self._durable_end_ns = 0
        self._closed = False
        self._last_flush = clock()
        self._stream = open(self.mcap_path, 'xb')
        self._mcap = McapWriter(
            self._stream,
            # chunks are closed here (size and time), never by the mcap writer itself
            chunk_size=1 << 62 if hasattr(McapWriter, _FINALIZE_CHUNK) else self._chunk_size,
            compression=self.compression,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
        )
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._stream.flush()
        self._write_metadata_yaml()

    # -- topics ---------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, *, qos: QosLike = None,
                  definition: Optional[str] = None,
                  type_hash: Optional[str] = None) -> int:
        """
        Register `topic` of message type 'pkg/msg/Type' (or 'pkg/Type'); return its channel id.

        qos: the offered QoS profile(s) (QosProfile, a list, or YAML text of bag format 8 or 9,
        written in this bag's version); default is one KEEP_LAST(10) RELIABLE VOLATILE
        profile. definition: the full ros2msg text; by
        default it is built from the .msg files (`msg_definitions.full_definition`).
        """
        name = schema_name(type_name)
        with self._lock:
            self._check_open()
            if topic in self._topics:
                known = self._topics[topic]
                if known.type_name != name:
                    raise ValueError(f'topic {topic} already registered as {known.type_name}')
                return known.channel_id
            schema_id = self._schemas.get(name)
            if schema_id is None:
                text = definition if definition is not None else full_definition(
                    name, self._search_paths)
                schema_id = self._mcap.register_schema(
                    name=name, encoding=SchemaEncoding.ROS2, data=text.encode('utf-8'))
                self._schemas[name] = schema_id
            qos_text = qos_yaml(qos, self.bag_format_version)
            if type_hash is None:
                type_hash = type_description_hash(name, self._search_paths)
            # both keys always, as rosbag2's MCAP plugin writes them (the hash may be '')
            metadata = {'offered_qos_profiles': qos_text, 'topic_type_hash': type_hash}
            channel_id = self._mcap.register_channel(
                topic=topic, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
                metadata=metadata)
            self._topics[topic] = _Topic(topic, name, channel_id, qos_text, type_hash)
            return channel_id

    # -- messages -------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, *,
              publish_time_ns: Optional[int] = None, sequence: Optional[int] = None) -> None:
        """Append one CDR-serialized message; log_time_ns is the sample's sim time [ns]."""
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise ValueError(f'log time must be >= 0 ns, got {log_time_ns} on {topic}')
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise KeyError(f'topic {topic} was not added (add_topic) before write')
            entry.sequence = entry.sequence + 1 if sequence is None else int(sequence)
            self._mcap.add_message(channel_id=entry.channel_id, log_time=log_time_ns,
                                   data=data, publish_time=publish,
                                   sequence=entry.sequence & 0xFFFFFFFF)
            entry.count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            self._end_ns = max(self._end_ns, log_time_ns)
            self._pending_messages += 1
            self._pending_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
            if (self._pending_bytes >= self._chunk_size
                    or self._clock() - self._last_flush >= self._flush_period_s):
                self._flush_locked()

    def add_attachment(self, name: str, data: bytes, media_type: str = 'text/plain',
                       log_time_ns: int = 0) -> None:
        """
        Store a file (the run's params YAML, its pattern) as an MCAP attachment.

        rosbag2 ignores attachments; `report` reads them to rebuild the scenario.
        """
        with self._lock:
            self._check_open()
            self._mcap.add_attachment(log_time=int(log_time_ns), create_time=int(log_time_ns),
                                      name=name, media_type=media_type, data=bytes(data))

    def maybe_flush(self) -> bool:
        """Flush if the flush period has passed (call from a timer when traffic stops)."""
        with self._lock:
            if self._closed or self._clock() - self._last_flush < self._flush_period_s:
                return False
            self._flush_locked()
            return True

    def flush(self) -> None:
        """Close the open chunk, hand it to the OS (fsync if asked), update metadata.yaml."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._last_flush = self._clock()
        if self._pending_messages == 0:
            return
        finalize = getattr(self._mcap, _FINALIZE_CHUNK, None)
        if finalize is None:
            return  # no hook in this mcap version: chunks close by size inside the writer
        finalize()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._pending_messages = 0
        self._pending_bytes = 0
        for entry in self._topics.values():
            entry.durable = entry.count
        self._durable_start_ns = self._start_ns
        self._durable_end_ns = self._end_ns
        self._write_metadata_yaml()

    # -- state ----------------------------------------------------------------------------
    @property
    def counts(self) -> Dict[str, int]:
        """Return the messages written per topic so far."""
        with self._lock:
            return {name: t.count for name, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        """Return the messages written so far, all topics."""
        with self._lock:
            return sum(t.count for t in self._topics.values())

    @property
    def closed(self) -> bool:
        """Return True once close() has run."""
        return self._closed

    def metadata(self, *, durable_only: bool = False) -> Dict[str, object]:
        """Return rosbag2's BagMetadata for what is written (or only flushed) so far."""
        with self._lock:
            return self._metadata(durable_only)

    def _metadata(self, durable_only: bool) -> Dict[str, object]:
        topics = [{
            'name': t.name, 'type': t.type_name, 'offered_qos_profiles': t.qos,
            'type_description_hash': t.type_hash,
            'message_count': t.durable if durable_only else t.count,
        } for t in self._topics.values()]
        start = self._durable_start_ns if durable_only else self._start_ns
        end = self._durable_end_ns if durable_only else self._end_ns
        return rosbag2_metadata(topics, self.mcap_path.name, start or 0, end,
                                ros_distro=self._ros_distro, custom_data=self._custom_data,
                                version=self.bag_format_version)

    def _write_metadata_yaml(self) -> None:
        if self.bag_dir is not None:
            write_text_atomic(self.bag_dir / METADATA_FILE,
                              dump_metadata_yaml(self._metadata(True)),
                              fsync=self._fsync)

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f'BagWriter for {self.mcap_path} is closed')

    # -- end ------------------------------------------------------------------------------
    def close(self) -> Dict[str, int]:
        """Finish the file (summary, rosbag2 metadata record, footer); return per-topic counts."""
        with self._lock:
            if not self._closed:
                if self._pending_messages:
                    self._flush_locked()
                final = self._metadata(False)
                self._mcap.add_metadata(METADATA_RECORD_NAME, {
                    METADATA_RECORD_KEY: yaml.safe_dump(final, sort_keys=False, width=1 << 16),
                })
                self._mcap.finish()
                self._stream.flush()
                if self._fsync:
                    os.fsync(self._stream.fileno())
                self._stream.close()
                self._closed = True
                for entry in self._topics.values():
                    entry.durable = entry.count
                self._durable_start_ns = self._start_ns
                self._durable_end_ns = self._end_ns
                self._write_metadata_yaml()
            return {name: t.count for name, t in self._topics.items()}

    def __enter__(self) -> 'BagWriter':
        """Return self."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the recording, also when the block raised."""
        self.close()

    def topics(self) -> List[str]:
        """Return the registered topic names in registration order."""
        with self._lock:
            return list(self._topics)
