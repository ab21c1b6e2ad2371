"""
Target arrivals (issue 16.4): per target, its planned tick, the beam error per axis, reached.

The planned tick of target j (visit order) is the tick at which the committed ref rests on
P(j): ref reaches P(j) at rest, generally between two ticks, so it is the tick nearest to P(j)
(max-norm) in the first run of ticks, from the arrival tick of target j-1 on, that lie within
band_m of P(j) (how far a ref at rest on P(j) moves in one tick: a_ref Tf^2 / 2 plus
rounding). Target 0 arrives at tick 0 (the run starts on it). The beam error is P(j) minus
the beam y_s + y_f at that tick, per axis [m]; reached: its Euclidean norm is within tol_m.
This is what a camera or a laser fires on.

ArrivalDetector works on the tick stream (feed one tick at a time, finish at the end), so the
sim node can publish one message per target as it happens (/dualstage/arrivals): at the tick
where ref is exactly on the target (tick-aligned arrivals), else at the first tick that leaves
the band. The offline run and `report` use `arrivals_of_trajectory` on the recorded arrays,
the same code. ArrivalStream is what the sim node runs: it pairs the ref sample of each tick
(/dualstage/ref, which may come before or after the tick's state) with the beam of that tick
and feeds the detector in tick order.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

REF_AT_TARGET_M = 1e-9     # [m] rounding allowance of the arrival band


@dataclass(frozen=True)
class TargetArrival:
    """One target's arrival: what /dualstage/arrivals carries."""

    index: int                          # row of the pattern file (0-based)
    visit: int                          # position in the visit order (0-based)
    tick: int                           # planned arrival tick (ref at rest on the target)
    beam_error_m: tuple[float, float]   # P - (y_s + y_f) at that tick, x and y [m]
    reached: bool                       # |beam_error_m| <= tol_m (Euclidean)


def arrival_band_m(a_ref_mps2: float, tf_s: float) -> float:
    """Return the band [m] around a target within which a ref at rest on it stays a tick."""
    return 0.5 * abs(a_ref_mps2) * tf_s ** 2 + REF_AT_TARGET_M


class ArrivalDetector:
    """Streaming arrival detection over ticks (module docstring)."""

    def __init__(self, targets_m: np.ndarray, band_m: float, tol_m: float,
                 file_index: Optional[Sequence[int]] = None) -> None:
        self.targets_m = np.asarray(targets_m, dtype=float).reshape(-1, 2)
        if not band_m >= 0.0 or not tol_m >= 0.0:
            raise ValueError(f'band_m and tol_m must be >= 0, got {band_m}, {tol_m}')
        self.band_m = float(band_m)
        self.tol_m = float(tol_m)
        n = len(self.targets_m)
        self.file_index = list(range(n)) if file_index is None else [int(i) for i in file_index]
        if len(self.file_index) != n:
            raise ValueError(f'file_index has {len(self.file_index)} entries for {n} targets')
        self._next = 0                       # visit index of the target awaited
        self._first = 0                      # tick of _buf[0]
        self._buf: list[tuple[np.ndarray, np.ndarray]] = []   # (ref, beam) per tick

    @property
    def done(self) -> bool:
        """Return True once every target has arrived."""
        return self._next >= len(self.targets_m)

    def _arrival(self, tick: int) -> TargetArrival:
        j = self._next
        beam = self._buf[tick - self._first][1]
        err = self.targets_m[j] - beam
        self._next += 1
        drop = tick - self._first            # the next search starts at this tick
        del self._buf[:drop]
        self._first = tick
        return TargetArrival(self.file_index[j], j, tick, (float(err[0]), float(err[1])),
                             bool(np.hypot(err[0], err[1]) <= self.tol_m))

    def _resolve(self, final: bool) -> list[TargetArrival]:
        out = []
        while not self.done and self._buf:
            if self._next == 0:
                out.append(self._arrival(self._first))
                continue
            p = self.targets_m[self._next]
            dist = np.array([np.max(np.abs(r - p)) for r, _ in self._buf])
            inside = np.flatnonzero(dist <= self.band_m)
            if inside.size == 0:
                if final:
                    break
                # nothing in band yet: keep only the last tick (a run may start there)
                keep = 0
                self._first += len(self._buf) - keep
                del self._buf[:len(self._buf) - keep]
                break
            start = int(inside[0])
            outside = np.flatnonzero(dist[start:] > self.band_m)
            if outside.size == 0 and not final:
                exact = np.flatnonzero(dist[start:] == 0.0)
                if exact.size:               # on the target: no later tick is nearer
                    out.append(self._arrival(self._first + start + int(exact[0])))
                    continue
                break                        # the run may go on: wait for more ticks
            end = start + (int(outside[0]) if outside.size else dist.size - start)
            out.append(self._arrival(self._first + start + int(np.argmin(dist[start:end]))))
        return out

    def feed(self, tick: int, ref_pos_m: Sequence[float],
             beam_pos_m: Sequence[float]) -> list[TargetArrival]:
        """Take tick `tick` (consecutive from 0); return the arrivals it settles."""
        if tick != self._first + len(self._buf):
            raise ValueError(f'tick {tick} out of order (expected '
                             f'{self._first + len(self._buf)})')
        self._buf.append((np.asarray(ref_pos_m, dtype=float).copy(),
                          np.asarray(beam_pos_m, dtype=float).copy()))
        return self._resolve(final=False)

    def finish(self) -> list[TargetArrival]:
        """End the stream: close an open run; targets never in band stay unarrived."""
        return self._resolve(final=True)


class ArrivalStream:
    """
    Pair ref and beam per tick from two unordered streams, feed an ArrivalDetector in order.

    The sim knows the beam of tick i when it publishes the tick's state, and the ref sample
    of tick i when /dualstage/ref brings it (the governor publishes a period ahead, but a
    late sample may come after the state). Tick i goes to the detector once both are known
    and every tick before it went. A duplicate (a tick re-sent, a sample delivered twice) or
    a sample of a tick already fed is ignored and counted.

    Lost ref samples: the governor publishes them in tick order on one reliable topic, so a
    sample of tick j means that a sample of an earlier tick not yet received was lost (a
    subscriber queue that overflowed on a loaded machine). Such a tick is fed with ref at
    infinity, i.e. outside every target's band (counted in lost_refs; a sample that still
    comes before the tick is fed replaces it). An arrival whose run of ticks holds a lost
    one is thus settled among the ticks received, and the stream never waits for a sample
    that cannot come.
    """

    def __init__(self, detector: ArrivalDetector) -> None:
        self.detector = detector
        self.next_tick = 0                    # the next tick to feed the detector
        self.ignored = 0                      # duplicates and samples of ticks already fed
        self.lost_refs = 0                    # ticks fed without their ref sample
        self.finished = False
        self._ref: dict[int, tuple[float, float]] = {}
        self._beam: dict[int, tuple[float, float]] = {}
        self._lost: set[int] = set()          # ticks whose ref sample is taken as lost
        self._newest_ref = -1

    @property
    def pending(self) -> int:
        """Return how many samples wait for their other half (or for an earlier tick)."""
        return len(self._ref) + len(self._beam)

    def _take(self, store: dict, tick: int, pos: Sequence[float]) -> list[TargetArrival]:
        if tick < 0:
            raise ValueError(f'tick {tick} is negative')
        replaces_lost = store is self._ref and tick in self._lost
        if self.finished or tick < self.next_tick or (tick in store and not replaces_lost):
            self.ignored += 1
            return []
        store[tick] = (float(pos[0]), float(pos[1]))
        self._lost.discard(tick)
        if store is self._ref:
            for lost in range(max(self._newest_ref + 1, self.next_tick), tick):
                if lost not in self._ref:
                    self._ref[lost] = (math.inf, math.inf)
                    self._lost.add(lost)
            self._newest_ref = max(self._newest_ref, tick)
        out: list[TargetArrival] = []
        while self.next_tick in self._ref and self.next_tick in self._beam:
            i = self.next_tick
            if i in self._lost:
                self._lost.discard(i)
                self.lost_refs += 1
            out += self.detector.feed(i, self._ref.pop(i), self._beam.pop(i))
            self.next_tick += 1
        return out

    def on_ref(self, tick: int, ref_pos_m: Sequence[float]) -> list[TargetArrival]:
        """Take the ref position [m] (x, y) of tick; return the arrivals that settles."""
        return self._take(self._ref, int(tick), ref_pos_m)

    def on_beam(self, tick: int, beam_pos_m: Sequence[float]) -> list[TargetArrival]:
        """Take the beam position y_s + y_f [m] (x, y) of tick; return the arrivals settled."""
        return self._take(self._beam, int(tick), beam_pos_m)

    def finish(self) -> list[TargetArrival]:
        """
        End the run: flush the detector over the ticks fed (once; later calls return []).

        Samples still without their other half (the ticks after a silent governor) are
        dropped: a target whose arrival they would decide stays unarrived.
        """
        if self.finished:
            return []
        self.finished = True
        self._ref.clear()
        self._beam.clear()
        self._lost.clear()
        return self.detector.finish()


def arrivals_of_trajectory(traj: Mapping[str, Any],
                           band_m: Optional[float] = None) -> list[TargetArrival]:
    """
    Return the arrivals of a recorded trajectory (visit order; missing ones left out).

    band_m defaults to arrival_band_m of the largest |ref''| recorded (what metrics uses).
    """
    ref = np.asarray(traj['ref_pos_m'], dtype=float)
    beam = np.asarray(traj['coarse_pos_m'], dtype=float) + np.asarray(traj['fine_pos_m'])
    tf = float(traj['tf_s'])
    if band_m is None:
        acc = np.asarray(traj['ref_acc_mps2'])
        band_m = arrival_band_m(float(np.max(np.abs(acc))) if acc.size else 0.0, tf)
    # the pattern file's index of each target in visit order (governor.visit_order)
    file_index = traj['visit_order'] if 'visit_order' in traj else None
    det = ArrivalDetector(np.asarray(traj['targets_m']), band_m, float(traj['target_tol_m']),
                          None if file_index is None else np.asarray(file_index))
    out: list[TargetArrival] = []
    for i in range(ref.shape[0]):
        out += det.feed(i, ref[i], beam[i])
    return out + det.finish()


def arrival_disagreements(recorded: Sequence[TargetArrival], computed: Sequence[TargetArrival],
                          tol_m: float = 1e-9) -> list[str]:
    """
    Return how the arrivals a run published differ from those computed from its trajectory.

    Compared per visit index: the file index, the tick and reached exactly, the beam error
    per axis to tol_m [m]. An empty list: they agree.
    """
    rec = {a.visit: a for a in recorded}
    com = {a.visit: a for a in computed}
    out = []
    for v in sorted(set(rec) | set(com)):
        a, b = rec.get(v), com.get(v)
        if a is None or b is None:
            which = 'recorded' if a is None else 'computed from the trajectory'
            target = (b or a).index       # type: ignore[union-attr]
            out.append(f'target {target} (visit {v}): no arrival {which}')
        elif (a.index, a.tick, a.reached) != (b.index, b.tick, b.reached) or max(
                abs(a.beam_error_m[0] - b.beam_error_m[0]),
                abs(a.beam_error_m[1] - b.beam_error_m[1])) > tol_m:
            out.append(f'visit {v}: recorded target {a.index} tick {a.tick} reached '
                       f'{a.reached} error {a.beam_error_m}, computed target {b.index} '
                       f'tick {b.tick} reached {b.reached} error {b.beam_error_m}')
    return out


def missed_targets(arrivals: Sequence[TargetArrival], file_index: Sequence[int],
                   name_of: Optional[Callable[[int], str]] = None,
                   tol_m: Optional[float] = None) -> list[str]:
    """
    Return one line per target not reached at its arrival tick, in visit order.

    file_index: the pattern file's index of each target in visit order; a target with no
    arrival at all (the run ended first) is named too. name_of(index) names a target
    (default 'target <index>'; Pattern.row_name adds its file row); tol_m, when given, is
    quoted beside the beam error (Euclidean, then per axis).
    """
    by_visit = {a.visit: a for a in arrivals}
    out = []
    for v, index in enumerate(file_index):
        a = by_visit.get(v)
        name = name_of(int(index)) if name_of is not None else f'target {int(index)}'
        if a is None:
            out.append(f'{name}: never arrived (the run ended first)')
        elif not a.reached:
            ex, ey = a.beam_error_m
            tol = f' > sim.target_tol_m {tol_m:g} m' if tol_m is not None else ''
            out.append(f'{name}: beam error {math.hypot(ex, ey):.3g} m{tol} at its arrival '
                       f'tick {a.tick} (x {ex:.3g} m, y {ey:.3g} m)')
    return out
