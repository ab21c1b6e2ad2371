"""
Outputs that cannot be written (issue 14.4): a full disk while recording, --out of simulate and
report not writable before the run or full after it.

Two kinds of full disk:
- a fake one, filesystem-free: the BagWriter's file sink (`_FileSink._write_raw`) takes bytes
  only up to a capacity of the file, then raises OSError(ENOSPC), as a write(2) on a full
  filesystem does (a short write first, then ENOSPC); cutting the file frees the space again;
- a real one, a small tmpfs mounted for the test (needs root and mount; skipped otherwise).
"""

import contextlib
import errno
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
import uuid

from hypothesis import given, HealthCheck, settings, strategies as st
import pytest

from dualstage_bag import bag_reader
from dualstage_bag import bag_writer
from dualstage_bag.bag_writer import BagWriteError, BagWriter
from dualstage_common.output_files import check_output_dir, OutputError, OutputFiles

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / 'config' / 'default.yaml'
MSGS = {
    'builtin_interfaces/Time': 'int32 sec\nuint32 nanosec\n',
    'std_msgs/Header': 'builtin_interfaces/Time stamp\nstring frame_id\n',
    'demo_msgs/Blob': 'std_msgs/Header header\nfloat64[] values\n',
}
BLOB_T = 'demo_msgs/msg/Blob'
PER_CHUNK = 20       # messages per chunk: CHUNK_SIZE / (payload + record overhead)
CHUNK_SIZE = 20_000  # bytes; payload ~1 kB, compression none: chunks of a known size


@pytest.fixture
def prefix(tmp_path):
    """Return an install prefix holding the test message under share/."""
    root = tmp_path / 'install'
    for name, text in MSGS.items():
        package, type_name = name.split('/')
        path = root / 'share' / package / 'msg' / f'{type_name}.msg'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(root)


def blob(prefix, i):
    """Return the CDR bytes of Blob i (stamp i ms, 120 values)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from dualstage_bag.msg_definitions import full_definition
    enc = serialize_dynamic(BLOB_T, full_definition(BLOB_T, [prefix]))[BLOB_T]
    stamp = {'sec': i // 1000, 'nanosec': (i % 1000) * 1_000_000}
    return enc({'header': {'stamp': stamp, 'frame_id': 'f'}, 'values': [float(i)] * 120})


def open_writer(path, prefix):
    writer = BagWriter(path, search_paths=[prefix], chunk_size=CHUNK_SIZE,
                       compression='none', flush_period_s=1.0, clock=lambda: 0.0)
    writer.add_topic('/blob', BLOB_T)
    return writer


def fill(writer, prefix, n):
    """Write n blobs; return how many were accepted before a BagWriteError (or n)."""
    payload = [blob(prefix, 0)]
    for i in range(n):
        try:
            writer.write('/blob', payload[0], i * 1_000_000)
        except BagWriteError:
            return i
    return n


class FakeDisk:
    """A disk holding `capacity` bytes of recordings (None: unlimited), all files together."""

    def __init__(self, capacity=None):
        self.capacity = capacity
        self.refusals = 0
        self.files = set()

    def used(self):
        return sum(path.stat().st_size for path in self.files if path.exists())

    def install(self, monkeypatch):
        disk = self

        def write_raw(sink, view):
            disk.files.add(Path(sink.path))
            room = len(view) if disk.capacity is None else disk.capacity - disk.used()
            if room <= 0:
                disk.refusals += 1
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return os.write(sink.fd, view[:room])

        monkeypatch.setattr(bag_writer._FileSink, '_write_raw', write_raw)
        return self


def chunk_offsets(tmp_path, prefix, chunks):
    """Return the file size after each of `chunks` complete chunks (an unlimited dry run)."""
    writer = open_writer(tmp_path / 'dry', prefix)
    offsets = []
    for k in range(chunks):
        fill(writer, prefix, PER_CHUNK)
        offsets.append(writer.durable_offset)
    writer.close()
    assert len(set(offsets)) == chunks  # every PER_CHUNK messages closed one chunk
    return offsets


def rosbags_count(bag_dir):
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag_dir)]) as reader:
        return sum(1 for _ in reader.messages())


def test_full_disk_stops_the_recording_and_leaves_a_complete_bag(tmp_path, prefix,
                                                                 monkeypatch):
    # room for two chunks and half of the third: the cut frees enough for the summary
    offsets = chunk_offsets(tmp_path, prefix, 2)
    disk = FakeDisk(offsets[1] + CHUNK_SIZE // 2).install(monkeypatch)
    bag = tmp_path / 'run'
    writer = open_writer(bag, prefix)
    accepted = fill(writer, prefix, 10 * PER_CHUNK)
    assert accepted == 3 * PER_CHUNK - 1  # the message that closed chunk 3 raised
    error = writer.error
    assert isinstance(error, BagWriteError) and error.errno == errno.ENOSPC
    assert error.filename == str(writer.mcap_path)
    assert str(error) == (f'cannot write {writer.mcap_path}: [Errno 28 ENOSPC] '
                          f'No space left on device')
    # the file was cut back to the end of chunk 2 at once
    assert writer.mcap_path.stat().st_size == writer.durable_offset == offsets[1]
    refusals = disk.refusals
    with pytest.raises(BagWriteError) as again:
        writer.write('/blob', blob(prefix, 1), 10**9)
    assert again.value is error and disk.refusals == refusals  # no new write was tried
    assert writer.maybe_flush() is False
    with pytest.raises(BagWriteError):
        writer.close()
    assert writer.closed and writer.complete
    assert writer.durable_counts == {'/blob': 2 * PER_CHUNK}
    summary = bag_reader.bag_summary(bag)
    assert summary.complete and summary.counts == {'/blob': 2 * PER_CHUNK}
    assert rosbags_count(bag) == 2 * PER_CHUNK
    meta = bag_reader.safe_load_no_aliases((bag / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['message_count'] == 2 * PER_CHUNK
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run_0.mcap']


def test_no_room_for_the_summary_leaves_whole_chunks_that_reindex_completes(
        tmp_path, prefix, monkeypatch):
    offsets = chunk_offsets(tmp_path, prefix, 2)
    disk = FakeDisk(offsets[1] + 40).install(monkeypatch)  # 40 bytes: no summary fits
    bag = tmp_path / 'run'
    writer = open_writer(bag, prefix)
    fill(writer, prefix, 10 * PER_CHUNK)
    with pytest.raises(BagWriteError, match='ENOSPC'):
        writer.close()
    assert not writer.complete
    assert writer.mcap_path.stat().st_size == offsets[1]  # ends on the last whole chunk
    report = bag_reader.ReadReport()
    assert sum(1 for _ in bag_reader.read_messages(bag, report=report)) == 2 * PER_CHUNK
    # the scan ends at the end of the file, not at a cut record
    assert report.complete is False and report.error.startswith('EndOfFile')
    with pytest.raises(BagWriteError):
        bag_reader.repair(bag)  # still full: the repair copy fails, the original is kept
    assert writer.mcap_path.stat().st_size == offsets[1]
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run_0.mcap']
    disk.capacity = None  # space freed
    assert bag_reader.repair(bag).messages == 2 * PER_CHUNK
    assert rosbags_count(bag) == 2 * PER_CHUNK


def test_pinned_mcap_has_the_state_a_checkpoint_restores():
    from mcap.writer import Writer
    # without it a full disk still leaves whole chunks, but never a summary
    writer = Writer(open(os.devnull, 'wb'))
    assert bag_writer._McapCheckpoint.supported(writer)


@settings(derandomize=True, max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(capacity=st.integers(0, 60_000), sizes=st.lists(st.integers(0, 3000), min_size=1,
                                                      max_size=80),
       period=st.integers(1, 9))
def test_any_full_disk_keeps_exactly_a_prefix_of_the_messages(prefix, capacity, sizes,
                                                              period):
    """Whatever the disk holds: no exception but BagWriteError, a readable prefix, no mix."""
    with tempfile.TemporaryDirectory() as tmp, pytest.MonkeyPatch.context() as patch:
        disk = FakeDisk(capacity).install(patch)
        bag = Path(tmp) / 'run'
        now = [0.0]
        try:
            writer = BagWriter(bag, search_paths=[prefix], chunk_size=8000,
                               compression='none', flush_period_s=1.0, clock=lambda: now[0])
        except BagWriteError:
            assert not bag.exists()
            return
        writer.add_topic('/blob', BLOB_T)
        accepted = 0
        for i, size in enumerate(sizes):
            now[0] = i / period  # a time flush every `period` messages
            try:
                writer.write('/blob', i.to_bytes(4, 'little') + bytes(size), i)
            except BagWriteError:
                break
            accepted += 1
        try:
            writer.close()
            failed = False
        except BagWriteError as exc:
            failed = True
            assert exc.errno == errno.ENOSPC and exc.filename == str(writer.mcap_path)
        kept = writer.durable_counts['/blob']
        assert kept <= accepted and (failed or kept == accepted == len(sizes))
        report = bag_reader.ReadReport()
        got = [int.from_bytes(m.data[:4], 'little')
               for m in bag_reader.read_messages(bag, report=report)]
        assert got == list(range(kept))  # the first `kept` messages, whole, in order
        assert report.complete == writer.complete
        if writer.complete:
            assert bag_reader.bag_summary(bag).counts == {'/blob': kept}
        else:
            assert writer.mcap_path.stat().st_size == writer.durable_offset
        assert disk.used() <= capacity


def test_error_while_closing_is_reported_too(tmp_path, prefix, monkeypatch):
    offsets = chunk_offsets(tmp_path, prefix, 1)
    FakeDisk(offsets[0] + 10).install(monkeypatch)
    writer = open_writer(tmp_path / 'run.mcap', prefix)
    assert fill(writer, prefix, PER_CHUNK + 5) == PER_CHUNK + 5  # 5 still pending
    assert writer.error is None
    with pytest.raises(BagWriteError, match='ENOSPC'):
        writer.close()  # the last chunk and the summary do not fit
    assert writer.durable_counts == {'/blob': PER_CHUNK}
    assert sum(1 for _ in bag_reader.read_messages(tmp_path / 'run.mcap')) == PER_CHUNK


def test_metadata_yaml_that_cannot_be_written_stops_the_recording(tmp_path, prefix,
                                                                  monkeypatch):
    writer = open_writer(tmp_path / 'run', prefix)
    fill(writer, prefix, PER_CHUNK - 1)
    real = bag_writer.write_text_atomic

    def full(path, text, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(bag_writer, 'write_text_atomic', full)
    assert fill(writer, prefix, 5) == 0
    assert writer.error.filename == str(tmp_path / 'run' / 'metadata.yaml')
    monkeypatch.setattr(bag_writer, 'write_text_atomic', real)
    with pytest.raises(BagWriteError, match='metadata.yaml'):
        writer.close()
    assert writer.complete  # the chunk itself was written: the summary holds it
    assert bag_reader.bag_summary(tmp_path / 'run').counts == {'/blob': PER_CHUNK}


def test_no_room_for_the_header_leaves_nothing(tmp_path, prefix, monkeypatch):
    FakeDisk(0).install(monkeypatch)
    with pytest.raises(BagWriteError, match='ENOSPC'):
        BagWriter(tmp_path / 'run', search_paths=[prefix])
    with pytest.raises(BagWriteError):
        BagWriter(tmp_path / 'one.mcap', search_paths=[prefix])
    assert list(tmp_path.iterdir()) == [tmp_path / 'install']


def test_write_text_atomic_leaves_no_temp_file(tmp_path):
    with pytest.raises(OSError):
        bag_writer.write_text_atomic(tmp_path / 'missing' / 'x.yaml', 'a')
    target = tmp_path / 'x.yaml'
    target.write_text('old')
    with pytest.raises(TypeError):
        bag_writer.write_text_atomic(target, b'not text')
    assert target.read_text() == 'old' and sorted(tmp_path.iterdir()) == [target]


# -- a real full filesystem ---------------------------------------------------------------
@contextlib.contextmanager
def mounted_tmpfs(mount, size):
    """Mount a tmpfs of `size` (mount -o size=) at `mount` (root and mount needed)."""
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here: {done.stderr.strip()}')
    try:
        yield mount
    finally:
        subprocess.run(['umount', '-l', str(mount)], check=False)


@pytest.fixture
def tiny_fs(tmp_path):
    """Return a 256 kB tmpfs mounted for the test."""
    with mounted_tmpfs(tmp_path / 'tiny', '256k') as mount:
        yield mount


def test_full_tmpfs_while_recording(tiny_fs, prefix):
    bag = tiny_fs / 'run'
    writer = open_writer(bag, prefix)
    accepted = fill(writer, prefix, 1000)  # 1 MB into 256 kB
    assert 0 < accepted < 300
    assert writer.error.errno == errno.ENOSPC and writer.error.filename.startswith(str(bag))
    with pytest.raises(BagWriteError):
        writer.close()
    kept = writer.durable_counts['/blob']
    assert kept > 0 and kept % PER_CHUNK == 0
    assert sum(1 for _ in bag_reader.read_messages(bag)) == kept
    if writer.complete:
        assert rosbags_count(bag) == kept


def fill_disk(folder):
    """Write a filler file into `folder` until its file system refuses (ENOSPC)."""
    with open(folder / 'filler', 'wb', buffering=0) as filler:
        with pytest.raises(OSError) as full:
            while True:
                filler.write(bytes(4096))
    assert full.value.errno == errno.ENOSPC


def test_status_file_is_still_updated_on_a_full_disk(tiny_fs):
    from dualstage_bag.status_file import STATUS_BLOCK_BYTES, write_status_file
    status = tiny_fs / 'recorder.status.json'
    write_status_file(status, json.dumps({'write_failure': None}))
    assert status.stat().st_size == STATUS_BLOCK_BYTES  # padded to a block it keeps
    fill_disk(tiny_fs)
    with pytest.raises(OSError) as no_room:  # what the replacement alone would do
        bag_writer.write_text_atomic(status, 'x')
    assert no_room.value.errno == errno.ENOSPC
    failure = 'cannot write run_0.mcap: [Errno 28 ENOSPC] No space left on device'
    write_status_file(status, json.dumps({'write_failure': failure}))  # in place
    assert json.loads(status.read_text()) == {'write_failure': failure}
    assert status.stat().st_size == STATUS_BLOCK_BYTES
    assert sorted(p.name for p in tiny_fs.iterdir()) == ['filler', 'recorder.status.json']
    with pytest.raises(OSError) as grown:  # a second block cannot be had
        write_status_file(status, json.dumps({'x': 'y' * STATUS_BLOCK_BYTES}))
    assert grown.value.errno == errno.ENOSPC
    assert json.loads(status.read_text()) == {'write_failure': failure}  # the old one kept


def test_status_text_is_padded_to_whole_blocks():
    from dualstage_bag.status_file import padded_status_text, STATUS_BLOCK_BYTES
    for body in ('{}', '{}\n', '"' + 'a' * (STATUS_BLOCK_BYTES - 3) + '"',
                 '"' + 'a' * (STATUS_BLOCK_BYTES - 2) + '"'):
        text = padded_status_text(body)
        assert len(text) % STATUS_BLOCK_BYTES == 0 and text.endswith('\n')
        # never a spare block: the body and its newline, then less than a block of spaces
        assert len(text) - (len(body.rstrip()) + 1) < STATUS_BLOCK_BYTES
        assert json.loads(text) == json.loads(body)
    with pytest.raises(ValueError, match='ASCII'):
        padded_status_text('"\u00e9"'.encode().decode('unicode_escape'))


# -- output folders -------------------------------------------------------------------------
def test_check_output_dir(tmp_path):
    assert check_output_dir(tmp_path / 'a' / 'b') == tmp_path / 'a' / 'b'
    assert list((tmp_path / 'a' / 'b').iterdir()) == []  # the probe is gone
    regular = tmp_path / 'file'
    regular.write_text('x')
    with pytest.raises(OutputError) as refused:
        check_output_dir(regular / 'out')
    assert str(regular / 'out') in str(refused.value)
    assert 'cannot create the output folder' in str(refused.value)
    with pytest.raises(OutputError, match='cannot create the output folder'):
        check_output_dir(regular)


def test_output_files_all_or_nothing(tmp_path):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'a.txt').write_text('old a')
    with pytest.raises(OutputError) as failed:
        with OutputFiles(out) as files:
            files.write_text('a.txt', 'new a')

            def full(path):
                path.write_bytes(b'half')
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            files.write('b.bin', full)
    assert str(failed.value) == (f'cannot write {out / "b.bin"}: [Errno 28 ENOSPC] '
                                 f'No space left on device')
    assert sorted(p.name for p in out.iterdir()) == ['a.txt']
    assert (out / 'a.txt').read_text() == 'old a'
    with OutputFiles(out) as files:
        files.write_text('a.txt', 'new a')
        files.write('b.bin', lambda path: path.write_bytes(b'b'))
    assert files.written == [out / 'a.txt', out / 'b.bin']
    assert sorted(p.name for p in out.iterdir()) == ['a.txt', 'b.bin']
    assert (out / 'a.txt').read_text() == 'new a'


@pytest.fixture(scope='module')
def short_run_files(tmp_path_factory):
    """Return (params, pattern) of a two-target run of the default scenario."""
    folder = tmp_path_factory.mktemp('short')
    pattern = folder / 'two.csv'
    pattern.write_text('x,y\n0.0,0.0\n0.004,0.003\n')
    return DEFAULT, pattern


def test_simulate_refuses_an_unwritable_out_before_the_run(tmp_path, capsys, monkeypatch,
                                                          short_run_files):
    from dualstage_sim import closed_loop, simulate_cli
    params, pattern = short_run_files
    regular = tmp_path / 'file'
    regular.write_text('x')

    def no_run(*args, **kwargs):
        raise AssertionError('the run started although --out is not writable')

    monkeypatch.setattr(closed_loop, 'run', no_run)
    status = simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                         '--out', str(regular / 'out'), '--no-progress'])
    captured = capsys.readouterr()
    assert status == simulate_cli.EXIT_USAGE == 2
    assert captured.out == ''
    assert f'--out: cannot create the output folder {regular / "out"}' in captured.err


def test_simulate_prints_the_metrics_when_out_is_full_after_the_run(tmp_path, capsys,
                                                                   monkeypatch,
                                                                   short_run_files):
    from dualstage_common import output_files
    from dualstage_sim import simulate_cli
    params, pattern = short_run_files
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'metrics.json').write_text('{"old": 1}\n')
    real_write = output_files.OutputFiles.write

    def write_fails_on_npz(self, name, fill):
        if name == 'trajectory.npz':
            def full(path):
                path.write_bytes(b'PK\x03\x04 half a zip')
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real_write(self, name, full)
        return real_write(self, name, fill)

    monkeypatch.setattr(output_files.OutputFiles, 'write', write_fails_on_npz)
    status = simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                         '--out', str(out), '--no-progress'])
    captured = capsys.readouterr()
    assert status == simulate_cli.EXIT_OUTPUT == 3
    metrics = json.loads(captured.out)
    assert metrics['points_total'] == 2 and metrics['points_reached'] == 2
    assert f'cannot write {out / "trajectory.npz"}: [Errno 28 ENOSPC]' in captured.err
    # nothing of this run is in --out, the old file is untouched, no temp file left
    assert sorted(p.name for p in out.iterdir()) == ['metrics.json']
    assert json.loads((out / 'metrics.json').read_text()) == {'old': 1}
    # the same run with a writable --out: every file, exit 0
    monkeypatch.setattr(output_files.OutputFiles, 'write', real_write)
    status = simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                         '--out', str(out), '--no-progress'])
    assert status == 0
    assert sorted(p.name for p in out.iterdir()) == ['metrics.json', 'params.json',
                                                     'trajectory.npz']
    assert json.loads((out / 'metrics.json').read_text()) == json.loads(
        capsys.readouterr().out)


def test_simulate_metrics_to_a_full_stdout(tmp_path, short_run_files):
    params, pattern = short_run_files
    with open('/dev/full', 'w') as full:
        done = subprocess.run(
            [sys.executable, '-m', 'dualstage_sim.simulate_cli', '--params', str(params),
             '--pattern', str(pattern), '--out', str(tmp_path / 'o'), '--no-progress'],
            stdout=full, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            env={**os.environ, 'PYTHONPATH': os.pathsep.join(
                [str(ROOT / p) for p in ('dualstage_common', 'dualstage_governor',
                                          'dualstage_mpc', 'dualstage_fine', 'dualstage_sim')]
                + [os.environ.get('PYTHONPATH', '')])})
    assert done.returncode == 3, done.stderr
    assert 'cannot write the metrics to stdout: [Errno 28]' in done.stderr
    assert 'Traceback' not in done.stderr
    assert (tmp_path / 'o' / 'metrics.json').is_file()  # the files were written first


def fill_up(folder):
    """Fill the filesystem of `folder` with one file; return it."""
    filler = folder / 'filler'
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        while True:
            os.write(fd, bytes(4096))
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


def test_simulate_refuses_a_full_tmpfs_before_the_run(tiny_fs, capsys, short_run_files):
    from dualstage_sim import simulate_cli
    params, pattern = short_run_files
    fill_up(tiny_fs)
    out = tiny_fs / 'out'
    status = simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                         '--out', str(out), '--no-progress'])
    captured = capsys.readouterr()
    assert status == simulate_cli.EXIT_USAGE
    assert f'--out: cannot write into the output folder {out}: [Errno 28 ENOSPC]' in \
        captured.err
    assert captured.out == '' and list(out.iterdir()) == []


def test_simulate_refuses_a_read_only_out(tmp_path, capsys, short_run_files):
    from dualstage_sim import simulate_cli
    params, pattern = short_run_files
    with mounted_tmpfs(tmp_path / 'ro', '64k') as mount:
        (mount / 'out').mkdir()
        subprocess.run(['mount', '-o', 'remount,ro', str(mount)], check=True)
        status = simulate_cli.simulate_main(['--params', str(params), '--pattern',
                                             str(pattern), '--out', str(mount / 'out'),
                                             '--no-progress'])
        captured = capsys.readouterr()
        assert status == simulate_cli.EXIT_USAGE and captured.out == ''
        assert (f'--out: cannot write into the output folder {mount / "out"}: '
                f'[Errno 30 EROFS] Read-only file system') in captured.err


def test_simulate_on_a_tmpfs_filled_during_the_run(tiny_fs, capsys, monkeypatch,
                                                   short_run_files):
    from dualstage_sim import closed_loop, simulate_cli
    params, pattern = short_run_files
    real_run = closed_loop.run

    def run_then_fill(*args, **kwargs):
        result = real_run(*args, **kwargs)
        fill_up(tiny_fs)  # another process took the space while the run ran
        return result

    monkeypatch.setattr(closed_loop, 'run', run_then_fill)
    out = tiny_fs / 'out'
    status = simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                         '--out', str(out), '--no-progress'])
    captured = capsys.readouterr()
    assert status == simulate_cli.EXIT_OUTPUT
    assert json.loads(captured.out)['points_reached'] == 2
    assert f'cannot write {out / "trajectory.npz"}: [Errno 28 ENOSPC]' in captured.err
    assert list(out.iterdir()) == []


def test_report_out_refused_before_reading_and_full_after(tmp_path, capsys, monkeypatch,
                                                         short_run_files):
    from dualstage_common import output_files
    from dualstage_sim import report_cli, simulate_cli
    params, pattern = short_run_files
    run = tmp_path / 'run'
    assert simulate_cli.simulate_main(['--params', str(params), '--pattern', str(pattern),
                                       '--out', str(run), '--no-progress']) == 0
    capsys.readouterr()
    regular = tmp_path / 'file'
    regular.write_text('x')
    assert report_cli.report_main([str(run), '--out', str(regular / 'rep')]) == 2
    assert f'--out: cannot create the output folder {regular / "rep"}' in \
        capsys.readouterr().err
    assert report_cli.report_main([str(tmp_path / 'missing')]) == 2
    assert not (tmp_path / 'missing').exists()  # a bad run path creates no folder
    capsys.readouterr()
    real_write = output_files.OutputFiles.write

    def full_on_fine_stroke(self, name, fill):
        if name == 'fine_stroke.png':
            def full(path):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real_write(self, name, full)
        return real_write(self, name, fill)

    monkeypatch.setattr(output_files.OutputFiles, 'write', full_on_fine_stroke)
    rep = tmp_path / 'rep'
    assert report_cli.report_main([str(run), '--out', str(rep)]) == report_cli.EXIT_OUTPUT
    captured = capsys.readouterr()
    assert json.loads(captured.out)['points_total'] == 2
    assert f'cannot write {rep / "fine_stroke.png"}: [Errno 28 ENOSPC]' in captured.err
    assert list(rep.iterdir()) == []  # metrics.json and the other PNGs were not kept


# -- the recorder process on a full disk ------------------------------------------------------
SOURCE_PATHS = [str(ROOT / pkg) for pkg in ('dualstage_common', 'dualstage_bag')]
# A guard against a hang only, never a speed check: the recorder exits about 0.1 s after its
# first failed write; before issue 14's fix it sometimes never did.
RECORDER_HANG_S = 120.0


@pytest.mark.ros
@pytest.mark.slow
def test_recorder_stops_at_a_full_disk(tmp_path):
    """
    A recorder on a 1 MB tmpfs under a flood that never stops: it exits 3 with one error line,
    its status file says why, and its bag opens (or `reindex` completes it).

    Chunks close at 256 kB at most, so the first one fits whatever the publishing speed. The
    publisher floods /dualstage/state (~5-10 kHz, losses included) until the recorder has
    exited: the recorder used to freeze in rmw_fastrtps's message-lost event (an AB-BA
    deadlock) or drain the flood for DRAIN_MAX_S after the write error.
    """
    with mounted_tmpfs(tmp_path / 'disk', '1m') as mount:
        bag = mount / 'run'
        status = mount / 'recorder.status.json'  # on the full disk, as bringup puts it
        outcome = record_until_full(bag, status, tmp_path / 'recorder')
        check_recorder_stopped(bag, status, *outcome)
        assert sorted(p.name for p in mount.rglob('*.tmp')) == []  # no temporary file left
        check_reindexable(bag, tmp_path / 'copy')


@pytest.mark.ros
def test_recorder_takes_no_qos_events_and_reports_a_write_error_at_once(tmp_path):
    """
    No subscription of the recorder has a QoS event handler: taking one (message_lost, or
    rclpy's default incompatible-QoS one) can deadlock with Fast DDS's receive thread under a
    flood (rmw_fastrtps 8.4, docs/internals.md). A write error is in the status file before
    the bag is closed.
    """
    import rclpy
    from rclpy.context import Context

    from dualstage_bag.recorder_node import RecorderNode
    context = Context()
    rclpy.init(context=context)
    status = tmp_path / 'status.json'
    node = RecorderNode(str(tmp_path / 'run'), status_file=str(status), context=context)
    try:
        from dualstage_common import topics
        assert len(node.subs) == len(topics.TOPIC_TYPES)
        assert [sub.event_handlers for sub in node.subs] == [[]] * len(topics.TOPIC_TYPES)
        failure = BagWriteError(tmp_path / 'run' / 'run_0.mcap',
                                OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
        node._on_write_failed(failure)
        written = json.loads(status.read_text())
        assert written['write_failure'] == str(failure) and written['closed'] is False
        assert 'ENOSPC' in written['write_failure']
        node.writer.close()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.ros  # imports rclpy (the recorder node module)
def test_drain_ends_at_a_write_error():
    """The stop-time drain takes no more once a write failed, however long the flood."""
    from types import SimpleNamespace

    from dualstage_bag.recorder_node import drain

    class Flood:
        """An executor whose every spin brings one more message, for ever."""

        def __init__(self, node):
            self.node = node
            self.spins = 0

        def spin_once(self, timeout_sec=None):
            self.spins += 1
            assert self.spins < 1000, 'the drain went on after the write error'
            self.node.received['/dualstage/state'] += 1
            if self.spins == 3:
                self.node.write_failure = BagWriteError(
                    'bag', OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))

    node = SimpleNamespace(received={'/dualstage/state': 0}, write_failure=None)
    flood = Flood(node)
    assert drain(flood, node, quiet_s=60.0, max_s=3600.0) == 3
    assert flood.spins == 3


def record_until_full(bag, status, logs):
    """
    Run a recorder into `bag`, publish StageStates until it exits; return its outcome.

    The recorder's stdout and stderr go to files (`logs`.out, .err: no pipe to fill). If it
    has not exited after RECORDER_HANG_S, SIGUSR1 makes it print its stacks (faulthandler)
    and the test fails with them.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import StageState

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [*SOURCE_PATHS, *filter(None, [os.environ.get('PYTHONPATH')])]))
    out_path, err_path = logs.with_suffix('.out'), logs.with_suffix('.err')
    with open(out_path, 'w') as out_file, open(err_path, 'w') as err_file:
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'dualstage_bag.recorder_node', '--out', str(bag),
             '--compression', 'none', '--status', str(status)],
            stdout=out_file, stderr=err_file, text=True, env=env, cwd=ROOT)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'full_disk_{uuid.uuid4().hex[:6]}', context=context)
    publisher = node.create_publisher(StageState, topics.STATE, qos_for(topics.STATE))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    msg = StageState()
    sent = 0
    hung = False
    try:
        for _ in range(3000):  # wait for the recorder's subscription (not a timing check)
            if publisher.get_subscription_count() or recorder.poll() is not None:
                break
            executor.spin_once(timeout_sec=0.01)
        assert publisher.get_subscription_count() == 1, 'the recorder did not subscribe'
        flood_start = time.monotonic()
        deadline = flood_start + RECORDER_HANG_S
        while recorder.poll() is None:  # the flood goes on while the recorder stops
            if time.monotonic() > deadline:
                hung = True
                recorder.send_signal(signal.SIGUSR1)
                time.sleep(1.0)
                break
            for _ in range(50):
                msg.step = sent
                msg.header.stamp.sec, ms = divmod(sent, 1000)
                msg.header.stamp.nanosec = ms * 1_000_000
                publisher.publish(msg)
                sent += 1
            executor.spin_once(timeout_sec=0.005)
    finally:
        if recorder.poll() is None:
            recorder.kill()
        recorder.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    print(f'full disk: the recorder exited {time.monotonic() - flood_start:.1f} s into the '
          f'flood, {sent} messages sent')  # for the log (-s), not checked
    out, err = out_path.read_text(), err_path.read_text()
    assert not hung, f'the recorder did not exit within {RECORDER_HANG_S} s:\n{err}\n{out}'
    return recorder.returncode, out, err, sent


def check_recorder_stopped(bag, status_file, returncode, out, err, sent):
    from dualstage_bag.recorder_node import EXIT_WRITE_FAILED
    assert returncode == EXIT_WRITE_FAILED, err + out
    errors = [line for line in err.splitlines() if 'ERROR' in line or 'error' in line]
    assert len(errors) == 1, err
    assert f'recording stopped: cannot write {bag}' in errors[0]
    assert '[Errno 28 ENOSPC] No space left on device' in errors[0]
    assert 'recorder: stopping (write error)' in out
    assert f'exit {EXIT_WRITE_FAILED}: write error' in out
    status = json.loads(status_file.read_text())
    assert status['write_failure'] == errors[0].split('recording stopped: ', 1)[1]
    assert status['received']['/dualstage/state'] > 0
    report = bag_reader.ReadReport()
    kept = sum(1 for _ in bag_reader.read_messages(bag, report=report))
    assert 0 < kept < sent
    assert f'with the {kept} messages of its complete chunks' in out or \
        f'holds {kept} messages in complete chunks but no summary' in out
    if report.complete:
        assert rosbags_count(bag) == kept
    return kept


def check_reindexable(bag, copy):
    """A copy of `bag` on a disk with room: `reindex` leaves every reader opening it whole."""
    import shutil

    from dualstage_bag import reindex_cli
    shutil.copytree(bag, copy)
    kept = sum(1 for _ in bag_reader.read_messages(copy))
    assert reindex_cli.main([str(copy)]) == reindex_cli.EXIT_OK
    assert bag_reader.bag_summary(copy).complete
    assert rosbags_count(copy) == kept
