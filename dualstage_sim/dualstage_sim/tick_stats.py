"""Realtime timing of a run: tick-period statistics and command round trips (ROS-free)."""

from __future__ import annotations

import json
import os
from pathlib import Path
import resource
from typing import Any, Mapping, Sequence

import numpy as np

# Percentiles reported for the tick period and the fine command round trip.
PERCENTILES = (50.0, 99.0)


def interval_stats_ms(values_s: Sequence[float]) -> dict[str, Any]:
    """Return count, mean, min, p50, p99 and max of values_s [s], in ms (None when empty)."""
    v = np.asarray(values_s, dtype=float) * 1e3
    if v.size == 0:
        return {'count': 0, 'mean_ms': None, 'min_ms': None, 'p50_ms': None, 'p99_ms': None,
                'max_ms': None}
    p50, p99 = np.percentile(v, PERCENTILES)
    return {'count': int(v.size), 'mean_ms': float(v.mean()), 'min_ms': float(v.min()),
            'p50_ms': float(p50), 'p99_ms': float(p99), 'max_ms': float(v.max())}


def tick_report(tick_times_s: Sequence[float], tf_s: float, nf: int, *,
                misses_fine: int, misses_coarse: int, overruns: int,
                fine_round_trip_s: Sequence[float] = (),
                fine_miss_ticks: Sequence[int] = (),
                extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """
    Return the timing report of a realtime run.

    tick_times_s: wall time (any monotonic origin) at which each tick i = 0, 1, ... was
    taken; the periods are their differences. Every tick is a fine deadline (the command of
    state i is due when tick i is taken, one Tf after state i), every tick i = k Nf with
    k > 0 a coarse one (the command of step k-1 by the end of its period).
    fine_round_trip_s: per fine command, wall time from the start of the tick that produced
    its state to its arrival at the sim (the deadline is one Tf after that start).
    fine_miss_ticks: the ticks whose fine command was missing; reported as a histogram over
    the tick's place j in its coarse period (misses piling up at one j point to a periodic
    load, e.g. the governor's or the MPC's work at the period start).
    """
    times = np.asarray(tick_times_s, dtype=float)
    ticks = int(times.size)
    fine_deadlines = max(ticks, 0)
    coarse_deadlines = (ticks - 1) // nf if ticks else 0
    report: dict[str, Any] = {
        'tf_s': float(tf_s),
        'ticks': ticks,
        'wall_s': float(times[-1] - times[0]) if ticks > 1 else 0.0,
        'tick_period': interval_stats_ms(np.diff(times)),
        'fine_round_trip': interval_stats_ms(fine_round_trip_s),
        'fine_deadlines': fine_deadlines,
        'deadline_misses_fine': int(misses_fine),
        'deadline_misses_fine_pct': _pct(misses_fine, fine_deadlines),
        'coarse_deadlines': coarse_deadlines,
        'deadline_misses_coarse': int(misses_coarse),
        'deadline_misses_coarse_pct': _pct(misses_coarse, coarse_deadlines),
        'fine_misses_by_tick_in_period': np.bincount(
            np.asarray(fine_miss_ticks, dtype=np.int64) % nf, minlength=nf).tolist(),
        'overruns': int(overruns),
        'cpu_s': process_cpu_s(),
        'loadavg': load_average(),
    }
    if extra:
        report.update(extra)
    return report


def _pct(count: int, total: int) -> float | None:
    return 100.0 * count / total if total else None


def process_cpu_s() -> float:
    """Return the user + system CPU time of this process [s]."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return float(usage.ru_utime + usage.ru_stime)


def load_average() -> list[float] | None:
    """Return the 1, 5 and 15 min load averages (None where the OS has none)."""
    try:
        return [float(x) for x in os.getloadavg()]
    except OSError:
        return None


def write_report(path: os.PathLike | str, report: Mapping[str, Any]) -> None:
    """Write a report as JSON (parent folders created)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
