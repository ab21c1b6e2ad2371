"""Lost-message detection from the `step` every dualstage message carries (ROS-free)."""

from __future__ import annotations

import struct
from typing import Dict, List, Optional, Tuple

# CDR layout of the start of every dualstage message: encapsulation (4 bytes), then
# std_msgs/Header { builtin_interfaces/Time stamp (int32 sec, uint32 nanosec);
# string frame_id }, then `string run_id` (dualstage_common.run_scope), then `uint64 step`.
# A string is a uint32 length (with the NUL, aligned to 4) and its bytes. Alignment counts
# from byte 4; a uint64 aligns to 8 in XCDR1 (what Fast DDS writes for ROS types,
# encapsulation 0x0000/0x0001) and to 4 in XCDR2 (0x0006/0x0007).
_ALIGN_U64 = {0x0000: 8, 0x0001: 8, 0x0006: 4, 0x0007: 4}
_LITTLE_ENDIAN_IDS = (0x0001, 0x0007)
_U32 = {True: struct.Struct('<I'), False: struct.Struct('>I')}
_U64 = {True: struct.Struct('<Q'), False: struct.Struct('>Q')}
_FRAME_ID_LENGTH_AT = 12      # absolute offset of the frame_id length field

# How many missing ranges a report lists (the count is always exact).
MAX_LISTED_RANGES = 20
# Widest step range tracked (one byte per step: 16 MiB, 4.6 h at 1 kHz). A step that would
# widen the range beyond it is counted as out of range, not tracked: a foreign or corrupt
# message must not make the recorder allocate gigabytes.
MAX_SPAN = 1 << 24


def message_step(data: bytes) -> Optional[int]:
    """
    Return the `step` field of a CDR-serialized dualstage message (Header, run_id, step).

    Reads the lengths of frame_id and run_id to find the field; returns None when the
    encapsulation is unknown or the buffer is too short for what its lengths say.
    """
    if len(data) < _FRAME_ID_LENGTH_AT + 4:
        return None
    encapsulation = (data[0] << 8) | data[1]
    align = _ALIGN_U64.get(encapsulation)
    if align is None:
        return None
    u32 = _U32[encapsulation in _LITTLE_ENDIAN_IDS]
    offset = _FRAME_ID_LENGTH_AT - 4                  # relative to byte 4
    for _ in range(2):                                # frame_id, run_id
        offset = (offset + 3) // 4 * 4
        if 4 + offset + 4 > len(data):
            return None
        (length,) = u32.unpack_from(data, 4 + offset)
        offset += 4 + length
    offset = 4 + (offset + align - 1) // align * align
    if offset + 8 > len(data):
        return None
    return _U64[encapsulation in _LITTLE_ENDIAN_IDS].unpack_from(data, offset)[0]


class StepGaps:
    """
    The steps seen on one topic: first, last, distinct, duplicates, and the missing ones.

    A topic whose publisher publishes every step (the sim's state at every tick, the
    governor's ref and coarse_ref) must show consecutive steps between the first and the
    last seen; each step missing in between is a lost message. Duplicates (the sim re-sends a
    state it waits on; a node answers it again) and out-of-order arrivals are allowed. A
    message lost after the last one seen cannot be told from the end of the stream.
    """

    def __init__(self) -> None:
        self.base: Optional[int] = None   # step of seen[0]
        self.seen = bytearray()
        self.first: Optional[int] = None  # lowest step seen
        self.last: Optional[int] = None   # highest step seen
        self.distinct = 0
        self.duplicates = 0
        self.unreadable = 0               # messages whose step could not be read
        self.out_of_range = 0             # steps beyond MAX_SPAN of the others

    def add(self, step: Optional[int]) -> None:
        """Count one message with this step (None: its step could not be read)."""
        if step is None:
            self.unreadable += 1
            return
        if self.base is None:
            self.base = step
            self.first = self.last = step
        elif max(self.last, step) - min(self.first, step) >= MAX_SPAN:
            self.out_of_range += 1
            return
        elif step < self.base:
            self.seen[0:0] = bytes(self.base - step)
            self.base = step
        index = step - self.base
        if index >= len(self.seen):
            self.seen.extend(bytes(index + 1 - len(self.seen)))
        if self.seen[index]:
            self.duplicates += 1
            return
        self.seen[index] = 1
        self.distinct += 1
        self.first = min(self.first, step)
        self.last = max(self.last, step)

    @property
    def missing(self) -> int:
        """Return how many steps between the first and the last seen never arrived."""
        if self.first is None:
            return 0
        return self.last - self.first + 1 - self.distinct

    def missing_ranges(self, limit: int = MAX_LISTED_RANGES) -> List[Tuple[int, int]]:
        """Return up to `limit` missing step ranges [a, b] (inclusive), lowest first."""
        ranges: List[Tuple[int, int]] = []
        if self.base is None:
            return ranges
        start = None
        for index, got in enumerate(self.seen):
            if not got and start is None:
                start = index
            elif got and start is not None:
                ranges.append((self.base + start, self.base + index - 1))
                start = None
                if len(ranges) >= limit:
                    break
        return ranges

    def report(self) -> Dict[str, object]:
        """Return the counts as a JSON-ready dict."""
        return {'first': self.first, 'last': self.last, 'distinct': self.distinct,
                'duplicates': self.duplicates, 'missing': self.missing,
                'unreadable': self.unreadable, 'out_of_range': self.out_of_range,
                'missing_ranges': [list(r) for r in self.missing_ranges()]}
