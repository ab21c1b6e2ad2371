"""Process scheduling for the realtime loop (ROS-free): SCHED_FIFO for every thread."""

from __future__ import annotations

import os

# Environment variable: if set to P > 0, a node process switches all its threads to
# SCHED_FIFO at priority P once its nodes are built (bringup --rt-priority sets it).
RT_PRIORITY_ENV = 'DUALSTAGE_RT_PRIORITY'


def rt_priority_from_env(env=os.environ) -> int:
    """Return the SCHED_FIFO priority asked for in RT_PRIORITY_ENV (0: none)."""
    try:
        return max(0, min(99, int(env.get(RT_PRIORITY_ENV, '0'))))
    except ValueError:
        return 0


def set_fifo_priority(priority: int) -> list[str]:
    """
    Put every thread of this process in SCHED_FIFO at priority (Linux, CAP_SYS_NICE).

    Called once the process is set up, not at exec: a process started in SCHED_FIFO was seen
    to spin at 100 % CPU inside its start-up (rclpy/DDS initialisation, 2 cores), starving the
    machine. Threads started later inherit the class. Return the problems (empty: done).
    """
    if priority <= 0:
        return []
    if not hasattr(os, 'sched_setscheduler'):
        return ['SCHED_FIFO is not available on this system']
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    problems = []
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            problems.append(f'thread {tid}: {exc.strerror}')
    return problems
