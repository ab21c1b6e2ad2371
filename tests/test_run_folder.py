"""Run folders (dualstage_common.run_folder): one folder per run, `latest`, --out checked."""

import datetime
import os

import pytest

from dualstage_common.run_folder import check_writable, LATEST, new_run_folder
from dualstage_common.run_folder import RunFolderError

NOW = datetime.datetime(2026, 12, 17, 11, 0, 0)


def test_each_run_gets_its_own_folder_and_latest_follows(tmp_path):
    first = new_run_folder(tmp_path, 'run', now=NOW)
    second = new_run_folder(tmp_path, 'run', now=NOW)        # same second: a suffix
    other = new_run_folder(tmp_path, 'sim', now=NOW)
    assert [first.name, second.name, other.name] == ['run_20261217-110000',
                                                     'run_20261217-110000_2',
                                                     'sim_20261217-110000']
    assert all(p.is_dir() and not any(p.iterdir()) for p in (first, second, other))
    latest = tmp_path / LATEST
    assert latest.is_symlink() and os.readlink(latest) == other.name   # relative
    assert latest.resolve() == other.resolve()


def test_a_named_run_folder_is_refused_if_it_exists(tmp_path):
    assert new_run_folder(tmp_path, name='mine').name == 'mine'
    with pytest.raises(RunFolderError, match='exists'):
        new_run_folder(tmp_path, name='mine')
    for bad in ('', 'a/b', '..', LATEST):
        with pytest.raises(RunFolderError):
            new_run_folder(tmp_path, name=bad)


def test_latest_never_replaces_a_real_file(tmp_path):
    (tmp_path / LATEST).write_text('mine')
    new_run_folder(tmp_path, now=NOW)
    assert (tmp_path / LATEST).read_text() == 'mine'


def test_out_must_be_a_writable_folder(tmp_path):
    assert check_writable(tmp_path / 'new' / 'deeper') == (tmp_path / 'new' / 'deeper')
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(RunFolderError, match='exists and is not a folder|cannot create'):
        check_writable(blocker)
    with pytest.raises(RunFolderError, match='cannot create'):
        check_writable(blocker / 'below')
    assert not list(tmp_path.glob('**/.write-probe-*'))


def test_a_full_or_read_only_out_is_refused(tmp_path):
    """/proc refuses new folders; a read-only folder refuses the probe file (not as root)."""
    if os.path.exists('/proc/self'):
        with pytest.raises(RunFolderError, match='cannot create|not writable'):
            check_writable('/proc/self/dualstage-out')
    ro = tmp_path / 'ro'
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip('this user writes anywhere (root): read-only not testable')
        with pytest.raises(RunFolderError, match='not writable'):
            check_writable(ro)
    finally:
        ro.chmod(0o700)
