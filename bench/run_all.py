#!/usr/bin/env python3
"""
Run every bench section in one run and write bench/results.json and bench/results.md.

Sections, in order: throughput, speed_search, realtime, lockstep_speed, mpc, governor, table1,
recorder, sweep; each is bench/<name>.py's bench_section(quick) (bench/report_format.py
describes the dict).
A module that does not exist is reported as missing, a section that raises or returns a
malformed dict as an error; the others still run. Each section runs in a process of its own
(a fresh interpreter: nothing one section installs, such as signal handlers, reaches the
next) under a wall-time bound (SECTION_TIMEOUT_S, scaled by --timeout-scale): a section that
outlives it is stopped (SIGTERM to its process group, SIGKILL after STOP_GRACE_S) and
reported as a timeout, so a run always completes. Each section's tables are printed
(markdown) as soon as it is done, with a progress line (its wall time) on stderr; at the end
a goals summary. Both result files are written atomically (temp file + rename,
SIGINT/SIGTERM held off during the renames): an interrupted run leaves the previous results
as they were. With --only, the other sections of an existing results.json in --out are kept
(marked with their own date).

Exit status: 0 when every section that exists ran (goals not met are measurements, not
failures), 1 when a section failed or timed out, 2 on bad arguments, 130 when interrupted.

Usage: python3 bench/run_all.py [--quick] [--only NAME ...] [--out DIR] [--timeout-scale F]
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.util
import json
import os
from pathlib import Path
import platform
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from typing import Any, Iterator

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

from report_format import check_section, goal_rows, markdown_table  # noqa: E402
from report_format import section_markdown  # noqa: E402

SECTIONS = ('throughput', 'speed_search', 'realtime', 'lockstep_speed', 'mpc', 'governor',
            'table1', 'recorder', 'sweep', 'arrival_stress')
# Wall-time bound per section [s]: about 3x its full run measured here on 2 cores (make bench,
# 256 s in all); a section not listed gets DEFAULT_TIMEOUT_S. A loaded machine can pass a
# larger --timeout-scale.
SECTION_TIMEOUT_S = {'throughput': 300.0, 'speed_search': 1500.0, 'realtime': 900.0,
                     'lockstep_speed': 300.0, 'mpc': 300.0, 'governor': 180.0, 'table1': 300.0,
                     'recorder': 180.0, 'sweep': 2400.0,   # sweep: 668 s for its 200 cases
                     'arrival_stress': 900.0}              # 268 s for its 90 cases
# speed_search: 522 s at a load of 4-6 (361 runs: 5 patterns x 5 governors, 88 + 24 sweep
# cases x 3 governors, half of the scaled cases refused at once)
DEFAULT_TIMEOUT_S = 600.0
STOP_GRACE_S = 10.0     # SIGTERM -> SIGKILL of a section's process group
EXIT_INTERRUPTED = 130
RESULTS_JSON = 'results.json'
RESULTS_MD = 'results.md'
SCHEMA = 1


def say(text: str) -> None:
    """Print a progress line on stderr."""
    print(f'run_all: {text}', file=sys.stderr, flush=True)


def now_iso() -> str:
    """Return the current UTC time, ISO 8601, to the second."""
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def git_commit() -> dict:
    """Return the checkout's commit and whether the tree has uncommitted changes."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(['git', *args], cwd=ROOT, capture_output=True, text=True,
                                 timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None
    status = git('status', '--porcelain', '--untracked-files=no')
    return {'commit': git('rev-parse', 'HEAD'), 'dirty': bool(status) if status is not None
            else None}


def machine_info() -> dict:
    """Return what the numbers depend on: cores, load, Python, platform, commit, date."""
    return {'cpu_count': os.cpu_count(), 'load_avg_start': list(os.getloadavg()),
            'python': platform.python_version(), 'implementation':
            platform.python_implementation(), 'platform': platform.platform(),
            'machine': platform.machine(), **git_commit(), 'date': now_iso()}


def load_module(name: str, bench_dir: Path | None = None) -> Any | None:
    """Import bench_dir/<name>.py (default BENCH) as module `name`; None if it is missing."""
    path = (bench_dir or BENCH) / f'{name}.py'
    if not path.is_file():
        return None
    if name in sys.modules and getattr(sys.modules[name], '__file__', None) == str(path):
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module   # by name, so multiprocessing can pickle its functions
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def run_section(name: str, quick: bool, bench_dir: Path | None = None) -> dict:
    """Run one section; return its record (status ok / missing / error, wall time)."""
    record: dict[str, Any] = {'name': name, 'status': 'ok', 'date': now_iso(), 'quick': quick}
    t0 = time.perf_counter()
    try:
        module = load_module(name, bench_dir)
        if module is None:
            record.update(status='missing', error=f'bench/{name}.py does not exist yet')
        elif not callable(getattr(module, 'bench_section', None)):
            record.update(status='error', error=f'bench/{name}.py has no bench_section()')
        else:
            sec = module.bench_section(quick=quick)
            check_section(sec)
            if sec['name'] != name:
                raise ValueError(f'section name {sec["name"]!r} is not {name!r}')
            record.update(sec)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # SystemExit too: one section must not end the run
        record.update(status='error', error=f'{type(exc).__name__}: {exc}',
                      traceback=traceback.format_exc())
    record['wall_s'] = round(time.perf_counter() - t0, 3)
    return record


def section_timeout_s(name: str, scale: float = 1.0) -> float:
    """Return the wall-time bound of section `name` [s]."""
    return SECTION_TIMEOUT_S.get(name, DEFAULT_TIMEOUT_S) * scale


def _stop_group(proc: subprocess.Popen, grace_s: float | None = None) -> None:
    """Stop a section process and everything it started: SIGTERM its group, then SIGKILL."""
    grace_s = STOP_GRACE_S if grace_s is None else grace_s
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, grace_s)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=wait_s)
            if sig == signal.SIGTERM:
                # the leader is gone; its children may not be
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            return
        except subprocess.TimeoutExpired:
            continue


def run_section_bounded(name: str, quick: bool, bench_dir: Path | None = None,
                        timeout_s: float | None = None) -> dict:
    """
    Run one section in a process of its own (run_section there), bounded by timeout_s.

    Return its record; a section over its bound is stopped and recorded with status
    'timeout', one whose process dies without a record as an error. A section interrupted
    by Ctrl-C (exit EXIT_INTERRUPTED) raises KeyboardInterrupt here too.
    """
    bench_dir = bench_dir or BENCH
    timeout_s = section_timeout_s(name) if timeout_s is None else timeout_s
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='run_all-') as tmp:
        result = Path(tmp) / 'record.json'
        cmd = [sys.executable, str(Path(__file__).resolve()), '--child', name,
               '--bench-dir', str(bench_dir), '--record', str(result)]
        proc = subprocess.Popen(cmd + (['--quick'] if quick else []), cwd=ROOT,
                                start_new_session=True)
        try:
            code = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _stop_group(proc)
            return {'name': name, 'status': 'timeout', 'date': now_iso(), 'quick': quick,
                    'error': f'timed out after {timeout_s:.0f} s (wall-time bound of the '
                    f'section) and was stopped', 'wall_s': round(time.perf_counter() - t0, 3)}
        except KeyboardInterrupt:
            _stop_group(proc)
            raise
        if code == EXIT_INTERRUPTED:
            raise KeyboardInterrupt
        try:
            record = json.loads(result.read_text())
        except (OSError, ValueError):
            record = {'name': name, 'status': 'error', 'date': now_iso(), 'quick': quick,
                      'error': f'the section process ended (exit {code}) without a record'}
    record['wall_s'] = round(time.perf_counter() - t0, 3)
    return record


def child_main(name: str, quick: bool, bench_dir: Path, record_path: Path) -> int:
    """Run one section in this (fresh) process and write its record as JSON."""
    try:
        record = run_section(name, quick, bench_dir)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    record_path.write_text(json.dumps(record))
    return 0


def record_markdown(record: dict) -> str:
    """Return a section record as markdown (the section, or what went wrong)."""
    if record['status'] == 'ok':
        return section_markdown(record)
    return f'## {record["name"]}: {record["status"].upper()}\n\n{record["error"]}'


def summary_rows(records: list[dict]) -> list[list]:
    """Return the goals summary rows: section, goal, measured, met, why."""
    rows = []
    for r in records:
        if r['status'] == 'ok':
            rows += goal_rows(r['goals'], r['name'])
        else:
            rows.append([r['name'], 'section runs', r['status'], 'NO', r['error'][:120]])
    return rows


def summary_markdown(records: list[dict]) -> str:
    """Return the goals summary table and the wall time per section."""
    goals = markdown_table(('section', 'goal', 'measured', 'met', 'why'), summary_rows(records))
    walls = markdown_table(('section', 'status', 'wall s', 'date', 'quick'),
                           [[r['name'], r['status'], round(r.get('wall_s', 0.0), 1),
                             r.get('date'), 'yes' if r.get('quick') else 'no']
                            for r in records])
    return f'## Goals\n\n{goals}\n\n## Sections\n\n{walls}'


def results_markdown(results: dict) -> str:
    """Return results.md: machine line, every section, the goals summary."""
    m = results['machine']
    commit = (m.get('commit') or 'unknown')[:12] + (' (uncommitted changes)' if m.get('dirty')
                                                    else '')
    head = ['# Bench results', '',
            f'`python bench/run_all.py{" --quick" if results["quick"] else ""}'
            f'{" --only " + " ".join(results["only"]) if results.get("only") else ""}` on '
            f'{m["date"]}, commit {commit}: {m["cpu_count"]} cores, load average (1 min) '
            f'{m["load_avg_start"][0]:.2f} at start, {m["load_avg_end"][0]:.2f} at end; '
            f'Python {m["python"]}, {m["platform"]}; {results["total_wall_s"]:.0f} s wall.',
            '', 'Generated by bench/run_all.py; the README quotes these numbers.']
    body = [record_markdown(r) for r in results['sections']]
    return '\n\n'.join(['\n'.join(head), *body, summary_markdown(results['sections'])]) + '\n'


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM off (delivered on exit): the renames are not cut in two."""
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def write_atomically(files: dict[Path, str]) -> None:
    """Write every file to a temp file in its folder, then rename them all into place."""
    temps = []
    umask = os.umask(0)
    os.umask(umask)
    try:
        for path, text in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
            temps.append((Path(tmp), path))
            os.fchmod(fd, 0o666 & ~umask)   # mkstemp makes 0600; results are shared files
            with os.fdopen(fd, 'w') as stream:
                stream.write(text)
                stream.flush()
                os.fsync(stream.fileno())
        with signals_held():
            for tmp, path in temps:
                os.replace(tmp, path)
    finally:
        for tmp, _ in temps:
            if tmp.exists():
                tmp.unlink()


def kept_sections(out: Path, names: list[str]) -> list[dict]:
    """Return the earlier records in out/results.json for the sections not run now."""
    try:
        old = json.loads((out / RESULTS_JSON).read_text())
        records = {r['name']: r for r in old.get('sections', []) if isinstance(r, dict)}
    except (OSError, ValueError, AttributeError):
        return []
    return [dict(records[n], kept_from_earlier_run=True) for n in SECTIONS
            if n not in names and n in records]


def order(records: list[dict]) -> list[dict]:
    """Return the records in SECTIONS order."""
    return sorted(records, key=lambda r: SECTIONS.index(r['name'])
                  if r['name'] in SECTIONS else len(SECTIONS))


def build_parser() -> argparse.ArgumentParser:
    """Return the command line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    p.add_argument('--quick', action='store_true', help="each section's quick variant")
    p.add_argument('--only', nargs='+', choices=SECTIONS, metavar='NAME',
                   help=f'run only these sections ({", ".join(SECTIONS)})')
    p.add_argument('--out', type=Path, default=BENCH, help='folder of results.json and '
                   'results.md (default: bench/)')
    p.add_argument('--timeout-scale', type=float, default=1.0, metavar='F',
                   help='multiply every section\'s wall-time bound by F (default: 1)')
    # internal: run one section in this process (the parent's child)
    p.add_argument('--child', help=argparse.SUPPRESS)
    p.add_argument('--bench-dir', type=Path, help=argparse.SUPPRESS)
    p.add_argument('--record', type=Path, help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the sections, print them, write the results; return the exit status."""
    args = build_parser().parse_args(argv)
    if args.child:
        return child_main(args.child, args.quick, args.bench_dir or BENCH, args.record)
    if not args.timeout_scale > 0:
        build_parser().error(f'--timeout-scale must be > 0, got {args.timeout_scale}')
    names = [n for n in SECTIONS if args.only is None or n in args.only]
    machine = machine_info()
    say(f'{len(names)} sections{" (quick)" if args.quick else ""}: {", ".join(names)}; '
        f'{machine["cpu_count"]} cores, load average {machine["load_avg_start"][0]:.2f}')
    t0 = time.perf_counter()
    records = []
    try:
        for i, name in enumerate(names, 1):
            bound = section_timeout_s(name, args.timeout_scale)
            say(f'[{i}/{len(names)}] {name} (at most {bound:.0f} s) ...')
            record = run_section_bounded(name, args.quick, timeout_s=bound)
            records.append(record)
            print(record_markdown(record) + '\n', flush=True)
            say(f'[{i}/{len(names)}] {name}: {record["status"]} in {record["wall_s"]:.1f} s'
                + (f' ({record["error"]})' if record['status'] != 'ok' else ''))
    except KeyboardInterrupt:
        say('interrupted: results not written (the previous ones are unchanged)')
        return EXIT_INTERRUPTED
    total = time.perf_counter() - t0
    machine['load_avg_end'] = list(os.getloadavg())
    run_records = records
    if args.only is not None:
        records = order(records + kept_sections(args.out, names))
    results = {'schema': SCHEMA, 'machine': machine, 'quick': args.quick,
               'only': args.only, 'total_wall_s': round(total, 3), 'sections': records}
    print(summary_markdown(run_records), flush=True)
    write_atomically({args.out / RESULTS_JSON: json.dumps(results, indent=1) + '\n',
                      args.out / RESULTS_MD: results_markdown(results)})
    failed = [r['name'] for r in run_records if r['status'] in ('error', 'timeout')]
    missing = [r['name'] for r in run_records if r['status'] == 'missing']
    say(f'{len(run_records)} sections in {total:.0f} s wall; results in '
        f'{args.out / RESULTS_JSON} and {args.out / RESULTS_MD}'
        + (f'; missing: {", ".join(missing)}' if missing else '')
        + (f'; FAILED: {", ".join(failed)}' if failed else ''))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
