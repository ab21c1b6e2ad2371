"""bench/run_all.py: sections collected, reported and written; missing or failing ones too."""

import json
from pathlib import Path
import sys
import textwrap

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT / 'bench') not in sys.path:
    sys.path.insert(0, str(ROOT / 'bench'))

import report_format  # noqa: E402
import run_all  # noqa: E402

OWN_SECTIONS = ('lockstep_speed', 'mpc', 'governor', 'table1')
# run_all runs every section in a process of its own; table1's pool starts workers
pytestmark = pytest.mark.process

GOOD = textwrap.dedent("""
    def bench_section(quick=False):
        return {'name': 'fake_good', 'title': 'A good section',
                'tables': [{'title': 'numbers', 'columns': ['a', 'b'],
                            'rows': [[1, 2.5], ['x', None]], 'notes': ['a note']}],
                'goals': [{'goal': 'a >= 1', 'measured': '1', 'met': True, 'why': ''},
                          {'goal': 'b >= 3', 'measured': '2.5', 'met': False, 'why': 'slow'}],
                'data': {'quick': quick}}
""")
FAKES = {
    'fake_good': GOOD,
    'fake_raises': "def bench_section(quick=False):\n    raise RuntimeError('boom in section')\n",
    'fake_exits': "import sys\ndef bench_section(quick=False):\n    sys.exit(3)\n",
    'fake_malformed': "def bench_section(quick=False):\n    return {'name': 'fake_malformed'}\n",
    'fake_no_entry': "X = 1\n",
    'fake_interrupted': "def bench_section(quick=False):\n    raise KeyboardInterrupt\n",
    # hangs, ignores SIGTERM, and leaves a grandchild that would hang too
    'fake_hangs': textwrap.dedent("""
        import os, signal, subprocess, sys, time
        def bench_section(quick=False):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'])
            with open(os.environ['FAKE_PIDS'], 'w') as f:
                f.write(f'{os.getpid()} {child.pid}')
            time.sleep(600)
    """),
    # a table1-style pool whose worker dies: a broken pool is reported, not waited on
    'fake_pool_dies': textwrap.dedent("""
        import os, signal
        import table1
        def die(job):
            os._exit(7)
        def bench_section(quick=False):
            signal.signal(signal.SIGTERM, lambda *_: None)   # as bringup and recorder do
            table1.run_jobs(die, [1, 2, 3], workers=2)
    """),
}


@pytest.fixture
def fake_bench(tmp_path, monkeypatch):
    """A bench folder of fake sections (plus 'fake_missing', which has no file)."""
    bench = tmp_path / 'bench'
    bench.mkdir()
    for name, text in FAKES.items():
        (bench / f'{name}.py').write_text(text)
    monkeypatch.setattr(run_all, 'BENCH', bench)
    yield bench
    for name in FAKES:
        sys.modules.pop(name, None)


def read_results(out):
    """Return (results.json parsed, results.md text)."""
    return json.loads((out / 'results.json').read_text()), (out / 'results.md').read_text()


def test_missing_raising_and_malformed_sections_are_reported_not_crashed(
        fake_bench, tmp_path, monkeypatch, capsys):
    names = ('fake_missing', 'fake_raises', 'fake_exits', 'fake_good', 'fake_malformed',
             'fake_no_entry')
    monkeypatch.setattr(run_all, 'SECTIONS', names)
    out = tmp_path / 'out'
    assert run_all.main(['--out', str(out)]) == 1   # a section failed
    results, md = read_results(out)
    status = {r['name']: r['status'] for r in results['sections']}
    assert [r['name'] for r in results['sections']] == list(names)
    assert status == {'fake_missing': 'missing', 'fake_raises': 'error', 'fake_exits': 'error',
                      'fake_good': 'ok', 'fake_malformed': 'error', 'fake_no_entry': 'error'}
    by_name = {r['name']: r for r in results['sections']}
    assert 'RuntimeError: boom in section' in by_name['fake_raises']['error']
    assert 'SystemExit' in by_name['fake_exits']['error']
    assert 'bench_section' in by_name['fake_no_entry']['error']
    good = by_name['fake_good']
    assert good['tables'][0]['rows'] == [[1, 2.5], ['x', None]]
    assert good['data'] == {'quick': False}
    assert [g['met'] for g in good['goals']] == [True, False]
    for key in ('cpu_count', 'load_avg_start', 'load_avg_end', 'python', 'commit', 'date'):
        assert key in results['machine'], key
    assert results['total_wall_s'] >= 0
    assert 'A good section' in md and 'fake_raises: ERROR' in md and 'fake_missing: MISSING' \
        in md
    printed = capsys.readouterr().out
    assert '| b >= 3 ' in printed and 'boom in section' in printed  # printed as it went


def test_only_keeps_the_other_sections_of_earlier_results(fake_bench, tmp_path, monkeypatch):
    monkeypatch.setattr(run_all, 'SECTIONS', ('fake_raises', 'fake_good'))
    out = tmp_path / 'out'
    run_all.main(['--out', str(out)])
    assert run_all.main(['--quick', '--only', 'fake_good', '--out', str(out)]) == 0
    results, md = read_results(out)
    by_name = {r['name']: r for r in results['sections']}
    assert list(by_name) == ['fake_raises', 'fake_good']
    assert by_name['fake_raises'].get('kept_from_earlier_run') is True
    assert by_name['fake_good']['data'] == {'quick': True}
    assert 'kept_from_earlier_run' not in by_name['fake_good']


def test_interrupted_run_leaves_the_previous_results_unchanged(fake_bench, tmp_path,
                                                               monkeypatch):
    out = tmp_path / 'out'
    monkeypatch.setattr(run_all, 'SECTIONS', ('fake_good',))
    run_all.main(['--out', str(out)])
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(run_all, 'SECTIONS', ('fake_good', 'fake_interrupted'))
    assert run_all.main(['--out', str(out)]) == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_atomic_write_leaves_no_temp_file_when_a_rename_fails(tmp_path, monkeypatch):
    target = tmp_path / 'results.json'
    target.write_text('old')

    def fail(*_):
        raise OSError('disk full')
    monkeypatch.setattr(run_all.os, 'replace', fail)
    with pytest.raises(OSError):
        run_all.write_atomically({target: 'new', tmp_path / 'results.md': 'new'})
    assert target.read_text() == 'old'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['results.json']


def test_markdown_table_pads_columns_and_right_aligns_numbers():
    text = report_format.markdown_table(['name', 'value'], [['a', 1.5], ['bb', None]])
    lines = text.splitlines()
    assert lines[0] == '| name | value |'
    assert lines[1] == '|------|------:|'
    assert lines[2] == '| a    |   1.5 |'
    assert lines[3] == '| bb   |     - |'


def test_check_section_refuses_a_row_of_the_wrong_width():
    sec = report_format.section('x', 'X', [{'title': 't', 'columns': ['a', 'b'],
                                            'rows': [[1]], 'notes': []}], [], {})
    with pytest.raises(ValueError, match='1 cells for 2 columns'):
        report_format.check_section(sec)


@pytest.mark.ros
def test_quick_run_of_the_own_sections_writes_parseable_results(tmp_path):
    out = tmp_path / 'out'
    try:
        status = run_all.main(['--quick', '--only', *OWN_SECTIONS, '--out', str(out)])
    finally:
        for name in OWN_SECTIONS:
            sys.modules.pop(name, None)
    results, md = read_results(out)
    errors = {r['name']: r.get('error') for r in results['sections'] if r['status'] != 'ok'}
    assert errors == {} and status == 0
    assert [r['name'] for r in results['sections']] == list(OWN_SECTIONS)
    assert results['quick'] is True
    for record in results['sections']:
        report_format.check_section({k: record[k] for k in
                                     ('name', 'title', 'tables', 'goals', 'data')})
        assert record['tables'] and record['goals'], record['name']
        assert record['title'] in md
        for t in record['tables']:
            assert t['title'] in md
    speed = next(r for r in results['sections'] if r['name'] == 'lockstep_speed')
    rows = {r['key']: r for r in speed['data']['rows']}
    assert set(rows) == {'simulate', 'graph_single'}
    # both ran the same quick pattern to its end: the same simulated time
    assert rows['simulate']['sim_s'] == pytest.approx(rows['graph_single']['sim_s'], abs=1e-9)
    assert all(r['status'] == 'finished' for r in rows.values())


def alive(pid):
    """Return True if process pid exists (and is not a zombie of ours)."""
    import os
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


def test_a_hanging_section_is_stopped_at_its_bound_and_reported(fake_bench, tmp_path,
                                                                monkeypatch):
    # The bound, not a timing assertion: the hanging section must be reported as a timeout
    # (however long the machine takes to get there) and leave no process behind, and the
    # sections after it still run.
    pids = tmp_path / 'pids'
    monkeypatch.setenv('FAKE_PIDS', str(pids))
    monkeypatch.setattr(run_all, 'SECTIONS', ('fake_hangs', 'fake_good'))
    monkeypatch.setattr(run_all, 'SECTION_TIMEOUT_S', {'fake_hangs': 3.0})
    monkeypatch.setattr(run_all, 'STOP_GRACE_S', 1.0)
    out = tmp_path / 'out'
    assert run_all.main(['--out', str(out)]) == 1
    results, md = read_results(out)
    by_name = {r['name']: r for r in results['sections']}
    assert by_name['fake_hangs']['status'] == 'timeout'
    assert 'timed out after 3 s' in by_name['fake_hangs']['error']
    assert by_name['fake_good']['status'] == 'ok'
    section_pid, grandchild_pid = map(int, pids.read_text().split())
    assert not alive(section_pid) and not alive(grandchild_pid)
    assert 'fake_hangs: TIMEOUT' in md


def test_a_section_whose_pool_worker_dies_fails_instead_of_hanging(fake_bench, tmp_path,
                                                                  monkeypatch):
    monkeypatch.setattr(run_all, 'SECTIONS', ('fake_pool_dies',))
    monkeypatch.setattr(run_all, 'SECTION_TIMEOUT_S', {'fake_pool_dies': 300.0})
    out = tmp_path / 'out'
    assert run_all.main(['--out', str(out)]) == 1
    results, _ = read_results(out)
    (record,) = results['sections']
    assert record['status'] == 'error' and 'worker died' in record['error'], record


def test_table1_pool_runs_jobs_on_clean_workers_after_signal_handlers():
    # spawn: a worker starts from a fresh interpreter, whatever the parent installed
    import signal
    import table1
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        assert table1.POOL_START_METHOD in ('spawn', 'forkserver')
        assert table1.run_jobs(abs, [-1, -2, 3], workers=2) == [1, 2, 3]
        assert table1.run_jobs(abs, [-4], workers=1) == [4]
    finally:
        signal.signal(signal.SIGTERM, previous)
