"""Bounded, safe reading of the input files a user names (params YAML, pattern CSV)."""

from __future__ import annotations

import errno
import os
import stat
from typing import Any

import yaml

# Size caps [bytes]. The default params file is ~10 KB and a 100,000-target pattern ~3 MB;
# anything near the caps is a wrong file (an image, a log, /dev/zero), not an input.
PARAMS_MAX_BYTES = 1 << 20   # 1 MiB
PATTERN_MAX_BYTES = 16 << 20  # 16 MiB
BAG_METADATA_MAX_BYTES = 16 << 20  # a bag's metadata.yaml: ~1 KB per topic

_KINDS = {
    stat.S_IFDIR: 'a directory', stat.S_IFCHR: 'a character device (e.g. /dev/zero)',
    stat.S_IFBLK: 'a block device', stat.S_IFIFO: 'a FIFO (named pipe)',
    stat.S_IFSOCK: 'a socket',
}


class InputFileError(ValueError):
    """An input file that cannot be read as one: the message names the file and the reason."""


def file_kind(mode: int) -> str:
    """Return what a st_mode is, in words ('a FIFO (named pipe)', 'a regular file', ...)."""
    if stat.S_ISREG(mode):
        return 'a regular file'
    return _KINDS.get(stat.S_IFMT(mode), 'not a regular file')


def read_input_file(path: str | os.PathLike, *, max_bytes: int, what: str) -> bytes:
    """
    Return the bytes of a regular file of at most max_bytes, or raise InputFileError.

    Nothing that is not a regular file is read: the file is opened non-blocking (a FIFO
    without a writer does not hang the open) and checked with fstat on the opened descriptor
    (no race between the check and the read), so a FIFO, a device such as /dev/zero, a
    directory or a socket is refused at once. A file over max_bytes is refused from its size
    (and at most max_bytes + 1 bytes are ever read, should it grow). `what` names the input in
    the message, e.g. 'params file'.
    """
    src = str(path)
    flags = os.O_RDONLY | getattr(os, 'O_NONBLOCK', 0) | getattr(os, 'O_NOCTTY', 0)
    try:
        fd = os.open(src, flags)
    except IsADirectoryError:
        raise InputFileError(f'{src}: {what} is a directory, not a regular file') from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if exc.errno == errno.ENXIO:  # a socket, or a FIFO opened for writing elsewhere
            reason = 'not a regular file'
        raise InputFileError(f'{src}: cannot read {what} ({reason})') from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputFileError(f'{src}: {what} is {file_kind(info.st_mode)}, not a regular '
                                 'file; refused without reading it')
        if info.st_size > max_bytes:
            raise InputFileError(f'{src}: {what} is {info.st_size} bytes, over the '
                                 f'{max_bytes}-byte limit')
        os.set_blocking(fd, True)
        chunks = []
        remaining = max_bytes + 1
        while remaining > 0:
            chunk = os.read(fd, min(remaining, 1 << 16))
            if not chunk:
                break
            chunks.append(chunk)
            remaining -= len(chunk)
        data = b''.join(chunks)
        if len(data) > max_bytes:
            raise InputFileError(f'{src}: {what} grew over the {max_bytes}-byte limit while '
                                 'being read')
        return data
    except OSError as exc:
        raise InputFileError(f'{src}: cannot read {what} ({exc.strerror or exc})') from None
    finally:
        os.close(fd)



class YamlAliasError(yaml.YAMLError):
    """A YAML alias in an input that must not have one (the message gives its line)."""


class NoAliasSafeLoader(yaml.SafeLoader):
    """
    PyYAML's SafeLoader that refuses any alias before building anything.

    An alias (and a merge key, which needs one) can make a few hundred bytes expand to
    gigabytes ("billion laughs"); neither rcl's params parser nor rosbag2 writes them.
    """

    def compose_node(self, parent, index):  # noqa: D102 - PyYAML hook
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise YamlAliasError(
                f'line {event.start_mark.line + 1}: alias *{event.anchor} refused: YAML '
                'aliases (and merge keys) are not accepted here, as in ROS 2')
        return super().compose_node(parent, index)


def safe_load_no_aliases(text: str) -> Any:
    """Return yaml.safe_load(text), refusing aliases (YamlAliasError, a yaml.YAMLError)."""
    return yaml.load(text, Loader=NoAliasSafeLoader)  # noqa: S506 - a SafeLoader
