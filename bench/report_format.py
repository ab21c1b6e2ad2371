"""
The bench sections' report format: builders for tables and goals, and their markdown.

Every bench module returns one section (bench_section(quick) -> dict, see the README's bench
part and docs/internals.md):
    {'name': str, 'title': str,
     'tables': [{'title': str, 'columns': [str, ...], 'rows': [[cell, ...], ...],
                 'notes': [str, ...]}],
     'goals': [{'goal': str, 'measured': str, 'met': bool, 'why': str}],
     'data': {...raw numbers, JSON-serialisable...}}
Cells are str, int, float or None. A module rounds its floats to the digits it means (the
rows go into results.json as they are); the markdown shows up to 6 significant digits.
Both a module's standalone main() and bench/run_all.py print a section with
section_markdown(), so the two paths print the same tables.
"""

from __future__ import annotations

import json
import math
from typing import Any, Iterable, Sequence


def table(title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]],
          notes: Iterable[str] = ()) -> dict:
    """Return a table dict; every row must have one cell per column."""
    rows = [list(r) for r in rows]
    for r in rows:
        if len(r) != len(columns):
            raise ValueError(f'table {title!r}: row {r!r} has {len(r)} cells for '
                             f'{len(columns)} columns')
    return {'title': title, 'columns': list(columns), 'rows': rows, 'notes': list(notes)}


def goal(text: str, measured: str, met: bool, why: str = '') -> dict:
    """Return a goal dict: what is wanted, what was measured, whether it was met and why."""
    return {'goal': text, 'measured': measured, 'met': bool(met), 'why': why}


def section(name: str, title: str, tables: list[dict], goals: list[dict],
            data: dict) -> dict:
    """Return a section dict (the bench_section interface)."""
    return {'name': name, 'title': title, 'tables': tables, 'goals': goals, 'data': data}


def check_section(sec: Any) -> None:
    """Raise ValueError if sec does not follow the bench_section interface or is not JSON."""
    if not isinstance(sec, dict):
        raise ValueError(f'bench_section returned {type(sec).__name__}, not dict')
    for key, kind in (('name', str), ('title', str), ('tables', list), ('goals', list),
                      ('data', dict)):
        if not isinstance(sec.get(key), kind):
            raise ValueError(f'section key {key!r} missing or not {kind.__name__}')
    for t in sec['tables']:
        if not isinstance(t, dict) or not {'title', 'columns', 'rows'} <= set(t):
            raise ValueError(f'malformed table in section {sec["name"]!r}: {t!r:.200}')
        for r in t['rows']:
            if len(r) != len(t['columns']):
                raise ValueError(f'table {t["title"]!r}: a row has {len(r)} cells for '
                                 f'{len(t["columns"])} columns')
    for g in sec['goals']:
        if not isinstance(g, dict) or not {'goal', 'measured', 'met'} <= set(g):
            raise ValueError(f'malformed goal in section {sec["name"]!r}: {g!r:.200}')
    json.dumps(sec, allow_nan=True)  # raises TypeError on what JSON cannot hold


def fmt_cell(value: Any) -> str:
    """Return a cell as text: None as '-', floats with up to 6 significant digits."""
    if value is None:
        return '-'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if math.isnan(value) or math.isinf(value):
            return str(value)
        return f'{value:.6g}'
    return str(value).replace('|', '\\|').replace('\n', ' ')


def _numeric(values: list[Any]) -> bool:
    present = [v for v in values if v is not None]
    return bool(present) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                 for v in present)


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Return a markdown table, columns padded (readable as plain text), numbers right."""
    text = [[fmt_cell(c) for c in columns]] + [[fmt_cell(c) for c in r] for r in rows]
    widths = [max(3, *(len(r[i]) for r in text)) for i in range(len(columns))]
    right = [_numeric([r[i] for r in rows]) for i in range(len(columns))]

    def line(cells: list[str]) -> str:
        return '| ' + ' | '.join(c.rjust(w) if rt else c.ljust(w)
                                 for c, w, rt in zip(cells, widths, right)) + ' |'

    rule = '|' + '|'.join(('-' * (w + 1) + ':') if rt else ('-' * (w + 2))
                          for w, rt in zip(widths, right)) + '|'
    return '\n'.join([line(text[0]), rule] + [line(r) for r in text[1:]])


def table_markdown(t: dict) -> str:
    """Return one table dict as markdown: bold title, the table, its notes."""
    parts = [f'**{t["title"]}**', '', markdown_table(t['columns'], t['rows'])]
    if t.get('notes'):
        parts += [''] + [f'- {n}' for n in t['notes']]
    return '\n'.join(parts)


def goal_rows(goals: Iterable[dict], section_name: str | None = None) -> list[list]:
    """Return goals as table rows (goal, measured, met[, why]), optionally with the section."""
    rows = []
    for g in goals:
        row = [g['goal'], g['measured'], 'yes' if g['met'] else 'NO', g.get('why', '')]
        rows.append(([section_name] if section_name is not None else []) + row)
    return rows


def section_markdown(sec: dict, level: int = 2) -> str:
    """Return a section as markdown: heading, every table, then its goals."""
    parts = [f'{"#" * level} {sec["title"]}']
    for t in sec['tables']:
        parts += ['', table_markdown(t)]
    if sec['goals']:
        parts += ['', '**Goals**', '',
                  markdown_table(('goal', 'measured', 'met', 'why'), goal_rows(sec['goals']))]
    return '\n'.join(parts)


def print_section(sec: dict) -> None:
    """Print a section's markdown on stdout (a module's standalone main() uses this)."""
    print(section_markdown(sec), flush=True)


def all_goals_met(sec: dict) -> bool:
    """Return True if every goal of the section was met."""
    return all(g['met'] for g in sec['goals'])
