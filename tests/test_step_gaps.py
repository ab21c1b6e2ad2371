"""Lost-message detection from the steps (dualstage_bag.step_gaps): no ROS needed."""

import random
import struct

from hypothesis import given, settings, strategies as st

from dualstage_bag.step_gaps import message_step, StepGaps


def cdr(step, frame_id=b'', encapsulation=0x0001, run_id=b'run-1', tail=b'\x00' * 16):
    """Return a hand-built CDR message: Header (stamp, frame_id), run_id, uint64 step."""
    little = encapsulation in (0x0001, 0x0007)
    align = 8 if encapsulation in (0x0000, 0x0001) else 4
    e = '<' if little else '>'
    body = struct.pack(e + 'iI', 5, 7)
    for text in (frame_id, run_id):
        body += b'\xee' * (-len(body) % 4)
        body += struct.pack(e + 'I', len(text) + 1) + text + b'\x00'
    body += b'\xee' * (-len(body) % align)     # padding (any bytes)
    body += struct.pack(e + 'Q', step) + tail
    return struct.pack('>H', encapsulation) + b'\x00\x00' + body


def test_step_is_read_for_every_encoding_and_frame_id_length():
    for encapsulation in (0x0000, 0x0001, 0x0006, 0x0007):
        for frame_id in (b'', b'a', b'abc', b'abcd', b'table', b'abcdefghijk'):
            for run_id in (b'', b'r', b'run-20261217-1a2b3c4d'):
                data = cdr(2**40 + 17, frame_id, encapsulation, run_id)
                assert message_step(data) == 2**40 + 17, (encapsulation, frame_id, run_id)


def test_unreadable_messages_give_none():
    assert message_step(b'') is None
    assert message_step(cdr(3)[:14]) is None                 # shorter than the header
    assert message_step(cdr(3, tail=b'')[:-1]) is None       # step cut off
    assert message_step(b'\x00\x02' + cdr(3)[2:]) is None    # parameter-list encoding
    huge = bytearray(cdr(3))
    huge[12:16] = struct.pack('<I', 10**6)                   # frame_id longer than the data
    assert message_step(bytes(huge)) is None
    assert message_step(cdr(3, run_id=b'x' * 40)[:40]) is None   # cut inside run_id


def test_consecutive_steps_with_duplicates_lose_nothing():
    gaps = StepGaps()
    for step in [0, 1, 2, 2, 3, 1, 4]:
        gaps.add(step)
    assert gaps.missing == 0 and gaps.duplicates == 2 and gaps.distinct == 5
    assert gaps.missing_ranges() == []
    assert gaps.report()['first'] == 0 and gaps.report()['last'] == 4


def test_gaps_are_counted_and_listed():
    gaps = StepGaps()
    for step in [10, 11, 14, 15, 19, None]:
        gaps.add(step)
    assert gaps.missing == 2 + 3 and gaps.unreadable == 1
    assert gaps.missing_ranges() == [(12, 13), (16, 18)]
    assert gaps.missing_ranges(limit=1) == [(12, 13)]
    assert StepGaps().missing == 0 and StepGaps().missing_ranges() == []


def test_a_step_far_from_the_others_is_counted_not_tracked():
    from dualstage_bag.step_gaps import MAX_SPAN
    gaps = StepGaps()
    for step in [5, 6, 2**63, 5 + MAX_SPAN, 7]:
        gaps.add(step)
    assert gaps.out_of_range == 2 and gaps.missing == 0 and gaps.last == 7
    assert len(gaps.seen) < 100


@settings(derandomize=True, max_examples=200, deadline=None)
@given(first=st.integers(0, 10**6), length=st.integers(1, 400),
       lost=st.sets(st.integers(0, 399)), seed=st.integers(0, 2**32 - 1),
       duplicates=st.integers(0, 30))
def test_missing_is_exactly_what_was_dropped_between_first_and_last(first, length, lost,
                                                                    seed, duplicates):
    # Any order, any duplicates: missing counts exactly the dropped steps that lie between
    # the lowest and the highest step that arrived, and the ranges list exactly them.
    rng = random.Random(seed)
    sent = [first + i for i in range(length)]
    arrived = [s for i, s in enumerate(sent) if i not in lost]
    arrived += [rng.choice(arrived) for _ in range(duplicates)] if arrived else []
    rng.shuffle(arrived)
    gaps = StepGaps()
    for step in arrived:
        gaps.add(step)
    if not arrived:
        assert gaps.missing == 0 and gaps.first is None
        return
    lo, hi = min(arrived), max(arrived)
    dropped_inside = [s for s in sent if lo < s < hi and s not in set(arrived)]
    assert gaps.missing == len(dropped_inside)
    assert gaps.duplicates == duplicates and gaps.distinct == len(set(arrived))
    listed = [s for a, b in gaps.missing_ranges(limit=10**6) for s in range(a, b + 1)]
    assert listed == dropped_inside
