"""
The recorder's status file: replaced atomically, and still updated on a full disk.

bringup polls it (ready, matched, progress, end event, write failure). The most important
update, "recording stopped: cannot write ...", comes when the disk is full, where a
replacement through a temporary file cannot get a block. So the text is padded with spaces
to whole blocks (JSON allows trailing whitespace): the file keeps blocks it already owns, and
when the replacement fails for lack of space the same-sized text is written over the old in
place, which needs no new block (tmpfs, ext4, xfs; not copy-on-write file systems).

An in-place write can be read half-done; bringup's reader then sees invalid JSON and reads
again at its next poll (dualstage_bringup.supervisor.read_status).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from dualstage_bag.bag_writer import write_text_atomic

# File-system block (and tmpfs page) size the text is padded to: a status is ~0.5 kB
STATUS_BLOCK_BYTES = 4096
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def padded_status_text(text: str) -> str:
    """Return `text` (ASCII JSON) padded with spaces to whole blocks, ending in a newline."""
    if not text.isascii():
        raise ValueError('the status text must be ASCII (json.dumps with ensure_ascii)')
    body = text.rstrip('\n')
    blocks = -(-(len(body) + 1) // STATUS_BLOCK_BYTES)
    return body.ljust(blocks * STATUS_BLOCK_BYTES - 1) + '\n'


def write_status_file(path: Path, text: str) -> None:
    """
    Replace `path` with `text` padded to whole blocks; on a full disk, overwrite in place.

    Raises the replacement's OSError when the disk is full and the old file is missing or
    smaller than the new text (growing it needs a block), and any other OSError as it is.
    """
    data = padded_status_text(text)
    try:
        write_text_atomic(path, data)
    except OSError as exc:
        if exc.errno not in _NO_SPACE or not _overwrite_same_size(path, data.encode('ascii')):
            raise


def _overwrite_same_size(path: Path, data: bytes) -> bool:
    """Write `data` over the file's own bytes if it has exactly that size; True if done."""
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError:
        return False
    try:
        if os.fstat(fd).st_size != len(data):
            return False
        written = 0
        while written < len(data):
            written += os.pwrite(fd, data[written:], written)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
