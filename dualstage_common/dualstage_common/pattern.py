"""Target patterns: CSV `x,y[,dwell_s]` in metres, one target per row, in visit order."""

from __future__ import annotations

import csv
from dataclasses import dataclass
import math
from pathlib import Path
import re
from typing import Sequence
import warnings

import numpy as np

from .input_files import InputFileError, PATTERN_MAX_BYTES, read_input_file

# A cell's number: plain ASCII decimal, optional exponent. Python's float() also takes
# '0.0_1' and full-width or other non-ASCII digits ('１２'): refused, not guessed.
_DECIMAL = re.compile(r'[-+]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][-+]?[0-9]+)?')


class PatternError(ValueError):
    """A pattern file that cannot be used; the message names the file, the row and the reason."""


class PatternWarning(UserWarning):
    """A pattern file that loads but looks suspicious (revisits, units); names the file."""


@dataclass(frozen=True)
class Pattern:
    """
    Targets P(i) in visit order.

    The machine starts at rest with the coarse stage and the beam on the first target; every
    later target is reached by the beam with zero reference velocity and held for its dwell.
    file_index[i] is the index in the pattern file (0 = its first target) of the i-th target
    visited: 0, 1, 2, ... as read, a permutation starting at 0 once reordered
    (dualstage_governor.visit_order), so arrivals and reports can name a target by its row.
    """

    targets_m: np.ndarray      # (M, 2) x, y [m]
    dwell_s: np.ndarray        # (M,) hold time at each target [s]
    source: str = '<memory>'
    file_index: np.ndarray | None = None   # (M,) index in the file; None: 0 .. M-1
    file_rows: tuple[int, ...] | None = None  # row (1 = header) of file target 0, 1, ...

    def __post_init__(self) -> None:
        t = np.asarray(self.targets_m, dtype=float)
        d = np.asarray(self.dwell_s, dtype=float)
        if t.ndim != 2 or t.shape[1] != 2 or t.shape[0] < 2:
            raise PatternError(f'{self.source}: needs at least two targets as (M, 2) x, y')
        if d.shape != (t.shape[0],):
            raise PatternError(f'{self.source}: dwell_s must have one value per target')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(d))):
            raise PatternError(f'{self.source}: targets and dwell must be finite')
        if np.any(d < 0):
            raise PatternError(f'{self.source}: dwell_s must be >= 0')
        m = t.shape[0]
        if self.file_index is None:
            idx = np.arange(m)
        else:
            raw = np.asarray(self.file_index)
            if raw.shape != (m,) or not np.issubdtype(raw.dtype, np.integer):
                raise PatternError(f'{self.source}: file_index must be {m} integers')
            idx = raw.astype(int)
            if idx[0] != 0 or not np.array_equal(np.sort(idx), np.arange(m)):
                raise PatternError(f'{self.source}: file_index must be a permutation of '
                                   f'0..{m - 1} starting at 0 (the first target of the file)')
        t.setflags(write=False)
        d.setflags(write=False)
        idx.setflags(write=False)
        object.__setattr__(self, 'targets_m', t)
        object.__setattr__(self, 'dwell_s', d)
        object.__setattr__(self, 'file_index', idx)
        if self.file_rows is not None:
            rows = tuple(int(r) for r in self.file_rows)
            if len(rows) != m:
                raise PatternError(f'{self.source}: file_rows must be {m} row numbers')
            object.__setattr__(self, 'file_rows', rows)

    def row_name(self, index: int) -> str:
        """Return how to name file target `index` (0 = the file's first): its row if known."""
        if self.file_rows is None:
            return f'target {int(index)}'
        return f'target {int(index)} (row {self.file_rows[int(index)]})'

    def __len__(self) -> int:
        """Return the number of targets."""
        return int(self.targets_m.shape[0])

    @property
    def in_file_order(self) -> bool:
        """Return True if the targets are in the order of the file (file_index 0, 1, ...)."""
        return bool(np.array_equal(self.file_index, np.arange(len(self))))

    def reordered(self, order: Sequence[int]) -> 'Pattern':
        """
        Return the pattern visited in `order` (indices into this pattern, starting at 0).

        Targets, dwells and file indices move together: the result's file_index still names
        the file's index of each target.
        """
        o = np.asarray(order)
        if o.shape != (len(self),) or not np.issubdtype(o.dtype, np.integer):
            raise PatternError(f'{self.source}: an order needs {len(self)} integer indices')
        if o[0] != 0 or not np.array_equal(np.sort(o), np.arange(len(self))):
            raise PatternError(f'{self.source}: an order must be a permutation of '
                               f'0..{len(self) - 1} starting at 0 (the start is fixed)')
        return Pattern(self.targets_m[o], self.dwell_s[o], self.source, self.file_index[o],
                       self.file_rows)

    @classmethod
    def from_points(cls, points: Sequence[Sequence[float]],
                    dwell_s: Sequence[float] | None = None) -> 'Pattern':
        """Build from a list of (x, y) [m], dwell 0 unless given."""
        pts = np.asarray(points, dtype=float)
        dw = np.zeros(len(pts)) if dwell_s is None else np.asarray(dwell_s, dtype=float)
        return cls(pts, dw)


def load_pattern_csv(path: str | Path, reach_m: tuple[float, float] | None = None) -> Pattern:
    """
    Read a pattern CSV with header `x,y` and optional `dwell_s`, in metres.

    reach_m is the reachable half-range per axis (coarse stroke plus fine field); a target
    outside it is refused. Every refusal names the file, the row (1 = header) and the reason.
    The file is UTF-8 (a byte-order mark is allowed), a regular file of at most
    PATTERN_MAX_BYTES (a FIFO or device is refused without reading it). Numbers are plain ASCII
    decimals ('0.01', '-2.5e-3'); '0.0_1' or full-width digits are refused, not guessed.

    Duplicates: a target equal to the previous one is refused (a zero-length move is a typo,
    not a visit). A later return to an earlier target is legitimate (re-inspecting a point)
    and is accepted with a PatternWarning naming both rows. A PatternWarning is also issued
    when the magnitudes suggest millimetres (every coordinate an integer, some |coordinate| >
    1 m): only a warning, since a large machine may mean it. With reach_m given, such values
    are refused by the reach check first, whose message carries the same millimetre hint.
    """
    path = Path(path)
    src = str(path)
    try:
        data = read_input_file(path, max_bytes=PATTERN_MAX_BYTES, what='pattern file')
    except InputFileError as exc:
        raise PatternError(str(exc)) from None
    try:
        text = data.decode('utf-8-sig')
    except UnicodeDecodeError as exc:
        row = data[:exc.start].count(b'\n') + 1
        raise PatternError(f'{src}: row {row}: not UTF-8 text (byte {exc.start})') from None
    lines = text.splitlines()
    if not any(line.strip() for line in lines):
        raise PatternError(f'{src}: file is empty (expected a header "x,y[,dwell_s]")')
    try:
        return _parse_rows(src, lines, reach_m)
    except csv.Error as exc:
        raise PatternError(f'{src}: row {_row_of(exc)}: not valid CSV ({exc})') from None


def _row_of(exc: csv.Error) -> int:
    """Return the row number _parse_rows attached to a csv.Error (0 if unknown)."""
    return int(getattr(exc, 'row_no', 0))


def _parse_rows(src: str, lines: list[str], reach_m: tuple[float, float] | None) -> Pattern:
    """Parse the CSV lines of load_pattern_csv; see there for the rules."""
    reader = csv.reader(lines)
    try:
        header = [h.strip().lower() for h in next(reader)]
    except csv.Error as exc:
        exc.row_no = 1  # type: ignore[attr-defined]
        raise
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise PatternError(f'{src}: row 1: repeated column(s) {repeated}')
    for col in ('x', 'y'):
        if col not in header:
            raise PatternError(f'{src}: row 1: missing column "{col}" (header is {header})')
    extra = [h for h in header if h not in ('x', 'y', 'dwell_s')]
    if extra:
        raise PatternError(f'{src}: row 1: unknown column(s) {extra}; expected x,y[,dwell_s]')
    ix, iy = header.index('x'), header.index('y')
    idw = header.index('dwell_s') if 'dwell_s' in header else None
    points: list[tuple[float, float]] = []
    dwell: list[float] = []
    rows_of: list[int] = []
    first_row: dict[tuple[float, float], int] = {}
    revisits: list[str] = []
    rows = iter(reader)
    row_no = 1
    while True:
        try:
            row = next(rows)
        except StopIteration:
            break
        except csv.Error as exc:
            exc.row_no = reader.line_num  # type: ignore[attr-defined]
            raise
        row_no = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise PatternError(
                f'{src}: row {row_no}: {len(row)} fields, header has {len(header)}')
        values = []
        columns = ((ix, 'x'), (iy, 'y')) + (((idw, 'dwell_s'),) if idw is not None else ())
        for i, name in columns:
            cell = row[i].strip()
            try:
                v = float(cell)
            except ValueError:
                raise PatternError(
                    f'{src}: row {row_no}: {name}={cell!r} is not a number') from None
            if not math.isfinite(v):
                raise PatternError(f'{src}: row {row_no}: {name}={cell!r} is not finite')
            if not _DECIMAL.fullmatch(cell):
                raise PatternError(
                    f'{src}: row {row_no}: {name}={cell!r} is not a plain decimal number '
                    "(ASCII digits, no '_'): write it as e.g. 0.01 or -2.5e-3")
            values.append(v)
        x, y = values[0], values[1]
        dw = values[2] if idw is not None else 0.0
        if dw < 0:
            raise PatternError(f'{src}: row {row_no}: dwell_s={dw} is negative')
        if reach_m is not None:
            for v, name, r in ((x, 'x', reach_m[0]), (y, 'y', reach_m[1])):
                if abs(v) > r:
                    hint = ' (values look like millimetres; the unit is metres)' \
                        if abs(v) > 1000 * r / 10 else ''
                    raise PatternError(
                        f'{src}: row {row_no}: {name}={v} m is outside the reachable range '
                        f'+-{r:.6g} m (coarse stroke + fine field){hint}')
        if points and (x, y) == points[-1]:
            raise PatternError(f'{src}: row {row_no}: duplicate of the previous target')
        if (x, y) in first_row:
            revisits.append(f'row {row_no} revisits row {first_row[(x, y)]}')
        else:
            first_row[(x, y)] = row_no
        points.append((x, y))
        dwell.append(dw)
        rows_of.append(row_no)
    if len(points) < 2:
        raise PatternError(f'{src}: needs at least two targets, found {len(points)}')
    if revisits:
        more = f' (+{len(revisits) - 3} more)' if len(revisits) > 3 else ''
        warnings.warn(PatternWarning(
            f'{src}: {len(revisits)} revisited target(s): {", ".join(revisits[:3])}{more}'),
            stacklevel=3)
    targets = np.array(points)
    hint = _units_hint(targets)
    if hint:
        warnings.warn(PatternWarning(f'{src}: {hint}'), stacklevel=3)
    return Pattern(targets, np.array(dwell), source=src, file_rows=tuple(rows_of))


def _units_hint(targets_m: np.ndarray) -> str:
    """Return why the magnitudes look like millimetres, or '' if they look like metres."""
    largest = float(np.max(np.abs(targets_m)))
    if largest > 1.0 and np.all(targets_m == np.round(targets_m)):
        return (f'every coordinate is an integer and the largest is {largest:g} m: '
                'the values look like millimetres (the unit is metres)')
    return ''
