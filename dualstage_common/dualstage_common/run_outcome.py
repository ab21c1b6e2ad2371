"""How a run ended, as the sim's exit status says it (ROS-free; bringup reads it)."""

from __future__ import annotations

import enum


class RunEnd(enum.IntEnum):
    """
    The sim process' exit status: how the run it owned ended.

    A supervisor (bringup) learns the outcome from this status and from the events on
    /dualstage/events (FINISHED, STALLED, ABORTED carry the cause), never from log text.
    """

    FINISHED = 0      # the governor's FINISHED event came and the settle time ran out
    STALLED = 3       # the governor's STALLED event: no progress toward the next target
    TIMEOUT = 4       # sim.max_run_time_s of sim time ran out first
    SAFE_STOP = 5     # a watchdog fired: the plants were brought to rest (ABORTED event)
    NOT_STARTED = 6   # the controllers never came (sim.start_timeout_s): nothing moved
    # 1: an error (traceback); 2: refused parameters or pattern (ParamError, PatternError)

    @property
    def finished(self) -> bool:
        """Return True for the one ending that is a completed run."""
        return self is RunEnd.FINISHED


def run_end_of(returncode: int | None) -> RunEnd | None:
    """Return the RunEnd of a sim exit status, or None for a status that is not one."""
    try:
        return RunEnd(returncode)
    except ValueError:
        return None
