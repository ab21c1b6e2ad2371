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

A write that fails (a full disk: ENOSPC, an I/O error) stops the recording at once: the file
is cut back to the end of the last completely written chunk (`durable_offset`), every later
write() raises the same BagWriteError (it names the file and the errno), and close() writes
the summary of what is durable (a few kB, often freed by the cut) and then raises it. If even
that cannot be written, the file stays cut at the last whole chunk without a summary
(`complete` is False): `bag_reader.read_messages` reads it as is, `bag_reader.repair` (the
`reindex` command) completes it once there is space.

Chunks are zstd-compressed when `zstandard` is installed, else lz4, else stored: ros2 bag
(Jazzy's mcap_vendor is built with both codecs), Foxglove, mcap and rosbags read all three.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
import errno as errno_codes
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
    """Write `text` to `path` through a temporary file and a rename (no temp file left)."""
    tmp = path.with_name(path.name + '.tmp')
    try:
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(text)
            if fsync:
                stream.flush()
                os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


class BagWriteError(OSError):
    """
    A write to a recording failed (disk full, I/O error); the recording stopped there.

    errno and filename are those of the failed write; str() is one line:
    'cannot write PATH: [Errno 28 ENOSPC] No space left on device'.
    """

    def __init__(self, path: Union[str, os.PathLike], cause: OSError) -> None:
        code = cause.errno
        name = errno_codes.errorcode.get(code, '?') if code is not None else '?'
        reason = cause.strerror or (os.strerror(code) if code is not None else str(cause))
        super().__init__(code, f'[Errno {code} {name}] {reason}', str(path))

    def __str__(self) -> str:
        """Return the one-line description."""
        return f'cannot write {self.filename}: {self.strerror}'


class _FileSink:
    """
    The MCAP writer's output: an unbuffered stream over one file descriptor.

    Every write() reaches the OS whole (short writes are continued) or raises OSError, so the
    file offset of the last complete write is always known; truncate() cuts the file back.
    """

    def __init__(self, path: Path) -> None:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, 'O_CLOEXEC', 0)
        self.path = path
        self.fd = os.open(path, flags, 0o644)
        self.position = 0

    def _write_raw(self, view: memoryview) -> int:
        return os.write(self.fd, view)

    def write(self, data: bytes) -> int:
        """Write all of `data` at the current position; return its length."""
        view = memoryview(data).cast('B')
        total = len(view)
        while view:
            written = self._write_raw(view)
            if written <= 0:  # a regular file never does this; do not loop forever
                raise OSError(errno_codes.EIO, os.strerror(errno_codes.EIO))
            self.position += written
            view = view[written:]
        return total

    def tell(self) -> int:
        """Return the file offset of the next write."""
        return self.position

    def flush(self) -> None:
        """Do nothing: nothing is buffered here."""

    def fileno(self) -> int:
        """Return the file descriptor."""
        return self.fd

    def truncate(self, size: int) -> None:
        """Cut the file to `size` bytes and continue writing there."""
        os.ftruncate(self.fd, size)
        os.lseek(self.fd, size, os.SEEK_SET)
        self.position = size

    def close(self) -> None:
        """Close the descriptor (once)."""
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


# The mcap 1.x Writer's private state restored to a checkpoint after a failed write
# (name-mangled attributes; _McapCheckpoint.supported says whether this mcap has them).
_MCAP_STATE = ('_Writer__chunk_indices', '_Writer__attachment_indexes',
               '_Writer__metadata_indexes', '_Writer__statistics', '_Writer__chunk_builder',
               '_Writer__record_builder', '_Writer__summary_offsets')


@dataclass
class _McapCheckpoint:
    """What the MCAP writer had written when the file last ended on a complete record."""

    offset: int
    chunk_indices: int
    attachment_indexes: int
    metadata_indexes: int
    statistics: object

    @staticmethod
    def supported(writer: McapWriter) -> bool:
        return all(hasattr(writer, name) for name in _MCAP_STATE)

    @classmethod
    def take(cls, writer: McapWriter, offset: int) -> '_McapCheckpoint':
        return cls(offset=offset,
                   chunk_indices=len(writer._Writer__chunk_indices),
                   attachment_indexes=len(writer._Writer__attachment_indexes),
                   metadata_indexes=len(writer._Writer__metadata_indexes),
                   statistics=copy.deepcopy(writer._Writer__statistics))

    def restore(self, writer: McapWriter) -> None:
        """Make the writer describe only what was complete at the checkpoint."""
        del writer._Writer__chunk_indices[self.chunk_indices:]
        del writer._Writer__attachment_indexes[self.attachment_indexes:]
        del writer._Writer__metadata_indexes[self.metadata_indexes:]
        writer._Writer__statistics = copy.deepcopy(self.statistics)
        writer._Writer__chunk_builder.reset()
        writer._Writer__record_builder.end()  # drop a record that was not written
        writer._Writer__summary_offsets.clear()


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

    Write errors: the first OSError of a write stops the recording (see the module docstring);
    write(), flush(), add_topic() and add_attachment() raise BagWriteError from then on,
    maybe_flush() returns False, close() finishes what it can and raises it. `error`,
    `complete`, `durable_counts` and `durable_offset` tell the caller what is on disk.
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
        self._complete = False
        self._error: Optional[BagWriteError] = None
        self._last_flush = clock()
        self._stream = _FileSink(self.mcap_path)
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
        self._checkpoint: Optional[_McapCheckpoint] = None
        try:
            self._mcap.start(profile=PROFILE, library=LIBRARY)
            self._checkpoint_now()
            self._write_metadata_yaml()
        except OSError as exc:
            # not even the header could be written: leave no file behind
            self._stream.close()
            for leftover in (self.mcap_path, ) + ((self.bag_dir / METADATA_FILE, )
                                                  if self.bag_dir is not None else ()):
                try:
                    leftover.unlink()
                except OSError:
                    pass
            if self.bag_dir is not None:
                try:
                    self.bag_dir.rmdir()
                except OSError:
                    pass
            raise (exc if isinstance(exc, BagWriteError)
                   else BagWriteError(self.mcap_path, exc)) from exc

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
            try:
                self._mcap.add_message(channel_id=entry.channel_id, log_time=log_time_ns,
                                       data=data, publish_time=publish,
                                       sequence=entry.sequence & 0xFFFFFFFF)
            except OSError as exc:  # an mcap without the chunk hook writes chunks here
                raise self._fail(exc) from exc
            entry.count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            self._end_ns = max(self._end_ns, log_time_ns)
            self._pending_messages += 1
            self._pending_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
            if (self._pending_bytes >= self._chunk_size
                    or self._clock() - self._last_flush >= self._flush_period_s):
                self._flush_checked()

    def add_attachment(self, name: str, data: bytes, media_type: str = 'text/plain',
                       log_time_ns: int = 0) -> None:
        """
        Store a file (the run's params YAML, its pattern) as an MCAP attachment.

        rosbag2 ignores attachments; `report` reads them to rebuild the scenario.
        """
        with self._lock:
            self._check_open()
            try:
                self._mcap.add_attachment(log_time=int(log_time_ns),
                                          create_time=int(log_time_ns), name=name,
                                          media_type=media_type, data=bytes(data))
                self._checkpoint_now()
            except OSError as exc:
                raise self._fail(exc) from exc

    def maybe_flush(self) -> bool:
        """Flush if the flush period has passed (call from a timer when traffic stops)."""
        with self._lock:
            if (self._closed or self._error is not None
                    or self._clock() - self._last_flush < self._flush_period_s):
                return False
            self._flush_checked()
            return True

    def flush(self) -> None:
        """Close the open chunk, hand it to the OS (fsync if asked), update metadata.yaml."""
        with self._lock:
            self._check_open()
            self._flush_checked()

    def _flush_checked(self) -> None:
        try:
            self._flush_locked()
        except OSError as exc:
            raise self._fail(exc) from exc

    def _checkpoint_now(self) -> None:
        """Remember the file as complete up to here (called after every complete write)."""
        if _McapCheckpoint.supported(self._mcap):
            self._checkpoint = _McapCheckpoint.take(self._mcap, self._stream.tell())

    def _fail(self, exc: OSError) -> BagWriteError:
        """Stop at the first write error: cut the file back to its last complete write."""
        if self._error is None:
            self._error = (exc if isinstance(exc, BagWriteError)
                           else BagWriteError(self.mcap_path, exc))
            self._cut_to_checkpoint()
        return self._error

    def _cut_to_checkpoint(self) -> None:
        if self._checkpoint is not None:
            try:
                self._stream.truncate(self._checkpoint.offset)
            except OSError:
                pass  # readers stop at the garbage after the last complete chunk anyway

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
        self._checkpoint_now()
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
    def durable_counts(self) -> Dict[str, int]:
        """Return the messages per topic in complete chunks (what a reader finds)."""
        with self._lock:
            return {name: t.durable for name, t in self._topics.items()}

    @property
    def closed(self) -> bool:
        """Return True once close() has run."""
        return self._closed

    @property
    def error(self) -> Optional[BagWriteError]:
        """Return the write error that stopped the recording, or None."""
        return self._error

    @property
    def complete(self) -> bool:
        """Return True once close() wrote the summary and footer (every reader opens it)."""
        return self._complete

    @property
    def durable_offset(self) -> int:
        """Return the file size up to the last complete write (chunk, attachment, header)."""
        return self._checkpoint.offset if self._checkpoint is not None else 0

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
            path = self.bag_dir / METADATA_FILE
            try:
                write_text_atomic(path, dump_metadata_yaml(self._metadata(True)),
                                  fsync=self._fsync)
            except OSError as exc:
                raise BagWriteError(path, exc) from exc

    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise ValueError(f'BagWriter for {self.mcap_path} is closed')

    # -- end ------------------------------------------------------------------------------
    def close(self) -> Dict[str, int]:
        """
        Finish the file (summary, rosbag2 metadata record, footer); return per-topic counts.

        After a write error (earlier, or now while finishing) the summary describes the
        complete chunks only; close() then raises the BagWriteError (see `complete`).
        """
        with self._lock:
            if not self._closed:
                if self._error is None:
                    try:
                        self._finish()
                    except OSError as exc:
                        self._fail(exc)
                if self._error is not None:
                    self._finish_after_error()
                self._closed = True
            if self._error is not None:
                raise self._error
            return {name: t.count for name, t in self._topics.items()}

    def _finish(self) -> None:
        if self._pending_messages:
            self._flush_locked()
        self._write_summary(self._metadata(False))
        self._stream.close()
        self._complete = True
        for entry in self._topics.values():
            entry.durable = entry.count
        self._durable_start_ns = self._start_ns
        self._durable_end_ns = self._end_ns
        self._write_metadata_yaml()

    def _write_summary(self, metadata: Dict[str, object]) -> None:
        self._mcap.add_metadata(METADATA_RECORD_NAME, {
            METADATA_RECORD_KEY: yaml.safe_dump(metadata, sort_keys=False, width=1 << 16),
        })
        self._mcap.finish()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())

    def _finish_after_error(self) -> None:
        """Write the summary of the complete chunks only, if the disk takes it."""
        if self._stream.fd >= 0:
            if self._checkpoint is not None:
                try:
                    self._cut_to_checkpoint()
                    self._checkpoint.restore(self._mcap)
                    self._write_summary(self._metadata(True))
                    self._complete = True
                except OSError:
                    self._cut_to_checkpoint()
            try:
                self._stream.close()
            except OSError:
                pass
        try:
            self._write_metadata_yaml()
        except OSError:
            pass  # the previous metadata.yaml (written at the last flush) stays

    def __enter__(self) -> 'BagWriter':
        """Return self."""
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Close the recording, also when the block raised (its exception then wins)."""
        try:
            self.close()
        except BagWriteError:
            if exc_type is None:
                raise

    def topics(self) -> List[str]:
        """Return the registered topic names in registration order."""
        with self._lock:
            return list(self._topics)
