"""
Run folders: every run writes into a folder of its own under --out, `latest` points at it.

ROS-free. `bringup` and `simulate` share the scheme (different prefixes, so `make run` and
`make simulate` never share a file): OUT/<prefix>_YYYYmmdd-HHMMSS[_N]/ and OUT/latest, a
relative symlink replaced atomically once the new folder exists.
"""

from __future__ import annotations

import datetime
import errno
import os
from pathlib import Path
from typing import Optional

LATEST = 'latest'


class RunFolderError(ValueError):
    """--out cannot hold a run (not a folder, not writable, or the name is taken)."""


def check_writable(out: os.PathLike | str) -> Path:
    """
    Create `out` if missing and prove it writable (a probe file); return it resolved.

    Raises RunFolderError naming the folder and the reason (EACCES, EROFS, ENOSPC...).
    """
    out = Path(out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise RunFolderError(f'--out {out}: exists and is not a folder') from None
    except OSError as exc:
        raise RunFolderError(f'--out {out}: cannot create it: {exc.strerror}') from None
    if not out.is_dir():
        raise RunFolderError(f'--out {out}: not a folder')
    probe = out / f'.write-probe-{os.getpid()}'
    try:
        with open(probe, 'wb') as stream:
            stream.write(b'\0' * 4096)
            stream.flush()
            os.fsync(stream.fileno())
    except OSError as exc:
        reason = 'disk full' if exc.errno == errno.ENOSPC else exc.strerror
        raise RunFolderError(f'--out {out}: not writable: {reason}') from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    return out


def new_run_folder(out: os.PathLike | str, prefix: str = 'run',
                   name: Optional[str] = None,
                   now: Optional[datetime.datetime] = None) -> Path:
    """
    Create and return a new, empty run folder under `out` and point OUT/latest at it.

    name: the folder's name (refused if it exists); default <prefix>_YYYYmmdd-HHMMSS, with
    _2, _3... appended when a run of the same second exists. mkdir is the lock: two runs
    never get the same folder.
    """
    out = check_writable(out)
    if name is not None:
        if not name or '/' in name or name in ('.', '..', LATEST):
            raise RunFolderError(f'run name {name!r}: one folder name, not {LATEST!r}')
        folder = out / name
        try:
            folder.mkdir()
        except FileExistsError:
            raise RunFolderError(f'{folder} exists; pass another name') from None
    else:
        stamp = (now or datetime.datetime.now()).strftime('%Y%m%d-%H%M%S')
        for n in range(1, 1000):
            folder = out / (f'{prefix}_{stamp}' + (f'_{n}' if n > 1 else ''))
            try:
                folder.mkdir()
                break
            except FileExistsError:
                continue
        else:
            raise RunFolderError(f'{out}: 999 runs named {prefix}_{stamp}* exist')
    point_latest(out, folder)
    return folder


def point_latest(out: Path, folder: Path) -> None:
    """Make OUT/latest a relative symlink to folder (atomic rename; a real file is kept)."""
    link = out / LATEST
    if link.exists() and not link.is_symlink():
        return  # not ours: never replace a real file or folder called latest
    tmp = out / f'.{LATEST}-{os.getpid()}'
    try:
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(folder.name, tmp)
        os.replace(tmp, link)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
