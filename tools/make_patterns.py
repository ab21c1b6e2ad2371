#!/usr/bin/env python3
"""
Generate the throughput patterns of config/patterns/ (issue 8): plain `x,y` CSVs in metres.

- random.csv: RANDOM_COUNT points drawn uniformly in +-RANDOM_HALF_RANGE_M per axis by
  numpy.random.default_rng(RANDOM_SEED) (PCG64), rounded to 0.1 mm, visited in draw order.
- dense_grid.csv: a serpentine grid of DENSE_COLS x DENSE_ROWS targets, cells DENSE_DX_M by
  DENSE_DY_M (finer than grid.csv's 30 mm x 10 mm, with the same 3:1 aspect), centred on 0.
- sparse_jumps.csv: SPARSE_POINTS, a few targets far apart (jumps of 0.14 to 0.4 m).

Every pattern lies well inside the governor's reach (coarse stroke 0.25 m - delta_pos).
Usage: python3 tools/make_patterns.py [--out config/patterns] [--check]
(--check: exit 1 if a file differs from what this script writes).
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

RANDOM_SEED = 20268          # issue 8
RANDOM_COUNT = 40
RANDOM_HALF_RANGE_M = 0.12
DENSE_COLS, DENSE_ROWS = 12, 10
DENSE_DX_M, DENSE_DY_M = 0.015, 0.005
SPARSE_POINTS = ((-0.2, -0.2), (0.2, 0.2), (-0.2, 0.2), (0.2, -0.2), (0.0, 0.0),
                 (0.14, 0.0), (-0.2, 0.1), (0.0, -0.2))


def random_points() -> np.ndarray:
    """Return the (RANDOM_COUNT, 2) seeded random targets [m], rounded to 0.1 mm."""
    rng = np.random.default_rng(RANDOM_SEED)
    pts = rng.uniform(-RANDOM_HALF_RANGE_M, RANDOM_HALF_RANGE_M, size=(RANDOM_COUNT, 2))
    return np.round(pts, 4)


def serpentine(cols: int, rows: int, dx_m: float, dy_m: float) -> np.ndarray:
    """Return a serpentine grid centred on 0: rows of cols targets, every other row reversed."""
    x0, y0 = -0.5 * (cols - 1) * dx_m, -0.5 * (rows - 1) * dy_m
    pts = []
    for r in range(rows):
        cs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        pts += [(x0 + c * dx_m, y0 + r * dy_m) for c in cs]
    return np.round(np.array(pts), 6)


def patterns() -> dict[str, np.ndarray]:
    """Return {file name: targets (M, 2) [m]} of every generated pattern."""
    return {'random.csv': random_points(),
            'dense_grid.csv': serpentine(DENSE_COLS, DENSE_ROWS, DENSE_DX_M, DENSE_DY_M),
            'sparse_jumps.csv': np.array(SPARSE_POINTS, dtype=float)}


def csv_text(points: np.ndarray) -> str:
    """Return the CSV text `x,y` with one target per row (the loader's format)."""
    return 'x,y\n' + ''.join(f'{x:.4f},{y:.4f}\n' for x, y in points)


def main(argv: list[str] | None = None) -> int:
    """Write (or --check) every pattern file."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--out', default=str(ROOT / 'config' / 'patterns'))
    p.add_argument('--check', action='store_true', help='compare instead of writing')
    args = p.parse_args(argv)
    out = Path(args.out)
    stale = []
    for name, pts in patterns().items():
        path, text = out / name, csv_text(pts)
        if args.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(str(path))
            continue
        path.write_text(text)
        print(f'wrote {path} ({len(pts)} targets)')
    if stale:
        print('make_patterns: out of date: ' + ', '.join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
