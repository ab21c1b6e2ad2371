"""
Run id: which run a message belongs to, so that two graphs on one ROS domain never mix.

ROS-free. Every dualstage message carries `string run_id` (right after its header). A node
publishes with its own run id and accepts only messages of that id; a foreign message is
counted per topic and ignored, never applied. bringup gives every node of a run the same new
id (`-p run_id:=...`); nodes started by hand take the parameter `run_id`, whose default is the
environment variable DUALSTAGE_RUN_ID or, unset, '' (so the nodes of one hand-started graph
agree without any setting, and never take a bringup run's messages).
"""

from __future__ import annotations

import os
import re
import secrets
import struct
from typing import Any, Callable, Dict, Optional

RUN_ID_PARAM = 'run_id'
RUN_ID_ENV = 'DUALSTAGE_RUN_ID'
MAX_RUN_ID_CHARS = 64
_RUN_ID_RE = re.compile(r'[A-Za-z0-9_.-]*')
_U32_LE = struct.Struct('<I')
_U32_BE = struct.Struct('>I')


def validate_run_id(run_id: str) -> str:
    """Return run_id if it is at most 64 of [A-Za-z0-9_.-], else raise ValueError."""
    if not isinstance(run_id, str) or len(run_id) > MAX_RUN_ID_CHARS or \
            not _RUN_ID_RE.fullmatch(run_id):
        raise ValueError(f'run_id: at most {MAX_RUN_ID_CHARS} characters of A-Z a-z 0-9 _ . '
                         f'-, got {run_id!r}')
    return run_id


def default_run_id() -> str:
    """Return the run id of a node started without the parameter: $DUALSTAGE_RUN_ID or ''."""
    return validate_run_id(os.environ.get(RUN_ID_ENV, ''))


def new_run_id(name: str) -> str:
    """
    Return a fresh run id: the run's name and 8 random hex digits (e.g. run_x-1a2b3c4d).

    It starts with a letter, so that `-p run_id:=...` (parsed as YAML) stays a string.
    """
    base = re.sub(r'[^A-Za-z0-9_.-]', '_', name)[:MAX_RUN_ID_CHARS - 10]
    if not base[:1].isalpha():
        base = 'r' + base
    return f'{base}-{secrets.token_hex(4)}'


def cdr_run_id(data: bytes) -> Optional[str]:
    """
    Return the run_id of a serialized dualstage message (CDR), or None if it cannot be read.

    Layout after the 4-byte encapsulation header: header.stamp (int32 sec, uint32 nanosec),
    header.frame_id (uint32 length incl. NUL, bytes), padding to 4, run_id (same encoding).
    """
    if len(data) < 16 or data[0] != 0:
        return None
    unpack = _U32_LE.unpack_from if data[1] & 1 else _U32_BE.unpack_from
    try:
        (n,) = unpack(data, 12)
        offset = 16 + n
        offset += (-offset + 4) % 4  # CDR alignment is relative to the payload start (4)
        (m,) = unpack(data, offset)
        if m < 1 or offset + 4 + m > len(data):
            return None
        return data[offset + 4:offset + 3 + m].decode('utf-8')
    except (struct.error, UnicodeDecodeError):
        return None


class RunScope:
    """
    One node's run: stamp outgoing messages with run_id, drop and count foreign incoming ones.

    on_foreign(topic, their_run_id) is called for the first foreign message of each topic
    (a node logs it once); `foreign` counts every one per topic.
    """

    def __init__(self, run_id: str,
                 on_foreign: Optional[Callable[[str, str], None]] = None) -> None:
        self.run_id = validate_run_id(run_id)
        self.foreign: Dict[str, int] = {}
        self._on_foreign = on_foreign

    def accepts(self, topic: str, msg: Any) -> bool:
        """Return True if msg belongs to this run; count (and report once) if it does not."""
        theirs = msg.run_id
        if theirs == self.run_id:
            return True
        count = self.foreign.get(topic, 0)
        self.foreign[topic] = count + 1
        if count == 0 and self._on_foreign is not None:
            self._on_foreign(topic, theirs)
        return False

    def accept(self, topic: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """Return a subscription callback that passes on only this run's messages."""
        run_id = self.run_id

        def filtered(msg: Any) -> None:
            if msg.run_id == run_id or self.accepts(topic, msg):
                callback(msg)

        return filtered

    def publisher(self, publisher: Any) -> 'RunPublisher':
        """Return publisher wrapped so that every message it publishes carries run_id."""
        return RunPublisher(publisher, self.run_id)

    @property
    def foreign_total(self) -> int:
        """Return the number of foreign messages ignored so far."""
        return sum(self.foreign.values())


class RunPublisher:
    """A publisher that sets msg.run_id before publishing; everything else is passed on."""

    def __init__(self, publisher: Any, run_id: str) -> None:
        self._publisher = publisher
        self._run_id = run_id

    def publish(self, msg: Any) -> None:
        """Stamp msg with the run id and publish it."""
        msg.run_id = self._run_id
        self._publisher.publish(msg)

    def __getattr__(self, name: str) -> Any:
        """Pass every other attribute (get_subscription_count, topic_name...) through."""
        return getattr(self._publisher, name)
