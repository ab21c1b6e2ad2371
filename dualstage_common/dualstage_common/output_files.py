"""
Output folders written all or nothing: checked before a run, staged, then renamed (ROS-free).

A command that writes a set of files into a folder (`simulate --out`, `report --out`) first
calls `check_output_dir` (fast refusal: the folder is created if missing and a probe file is
written and removed), runs, then writes every file through one `OutputFiles`: each file goes
to a staging folder inside the output folder (same filesystem), and only when every file was
written whole are they renamed (os.replace, atomic per file) to their final names. A write
that fails (disk full, read-only, I/O error) removes the staging folder and raises
OutputError naming the file: the output folder keeps what it held before, never a mix of an
old run and a half-written new one.
"""

from __future__ import annotations

import errno as errno_codes
import os
from pathlib import Path
import shutil
import tempfile
from typing import Callable, Dict, List, Optional, TypeVar, Union

PathLike = Union[str, os.PathLike]
T = TypeVar('T')
STAGING_PREFIX = '.staging-'
PROBE_PREFIX = '.write-probe-'


class OutputError(OSError):
    """An output file or folder that cannot be written; str() names the path and the reason."""

    def __init__(self, path: PathLike, cause: BaseException, action: str = 'cannot write'
                 ) -> None:
        self.path = Path(path)
        self.cause = cause
        code = getattr(cause, 'errno', None)
        super().__init__(code, describe_os_error(cause), str(path))
        self.action = action

    def __str__(self) -> str:
        """Return 'cannot write PATH: [Errno 28 ENOSPC] No space left on device'."""
        return f'{self.action} {self.path}: {self.strerror}'


def describe_os_error(exc: BaseException) -> str:
    """Return '[Errno 28 ENOSPC] No space left on device' for an OSError, else str(exc)."""
    code = getattr(exc, 'errno', None)
    if isinstance(exc, OSError) and code is not None:
        name = errno_codes.errorcode.get(code, '?')
        return f'[Errno {code} {name}] {exc.strerror or os.strerror(code)}'
    return f'{type(exc).__name__}: {exc}'


def check_output_dir(path: PathLike) -> Path:
    """
    Create the output folder `path` if missing and prove it writable; return it.

    Writes one byte to a probe file in it and removes it. Raises OutputError naming the path
    when the folder cannot be created (a path under a regular file, a read-only filesystem,
    no permission) or the probe cannot be written (also a full disk).
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(out, exc, 'cannot create the output folder') from exc
    try:
        fd, probe = tempfile.mkstemp(prefix=PROBE_PREFIX, dir=out)
    except OSError as exc:
        raise OutputError(out, exc, 'cannot write into the output folder') from exc
    try:
        try:
            if os.write(fd, b'\0') != 1:
                raise OSError(errno_codes.ENOSPC, os.strerror(errno_codes.ENOSPC))
        finally:
            os.close(fd)
    except OSError as exc:
        raise OutputError(out, exc, 'cannot write into the output folder') from exc
    finally:
        _remove_quietly(Path(probe))
    return out


def _remove_quietly(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


class OutputFiles:
    """
    Write a set of files into `folder` all or nothing (a context manager).

    `write(name, fill)` calls fill(staging_path) to write one file (fill returns anything); a
    failing write raises OutputError naming `folder/name` and discards every staged file. On
    a clean exit of the with-block every staged file is renamed to its final name; on an
    exception nothing is renamed and the staging folder is removed.
    """

    def __init__(self, folder: PathLike) -> None:
        self.folder = Path(folder)
        self._staged: Dict[str, Path] = {}
        self._staging: Optional[Path] = None
        self.written: List[Path] = []

    def __enter__(self) -> 'OutputFiles':
        """Create the staging folder inside the output folder."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.folder))
        except OSError as exc:
            raise OutputError(self.folder, exc, 'cannot write into the output folder') from exc
        return self

    def write(self, name: str, fill: Callable[[Path], T]) -> T:
        """Write one file: fill(staging path of `name`); raise OutputError if it fails."""
        if self._staging is None:
            raise RuntimeError('OutputFiles.write outside its with-block')
        if Path(name).name != name:
            raise ValueError(f'output file name must be a plain name, got {name!r}')
        if name in self._staged:
            raise ValueError(f'output file {name} written twice')
        staged = self._staging / name
        try:
            result = fill(staged)
        except OSError as exc:
            self._discard()
            raise OutputError(self.folder / name, exc) from exc
        self._staged[name] = staged
        return result

    def write_text(self, name: str, text: str) -> None:
        """Write a UTF-8 text file."""
        self.write(name, lambda path: path.write_text(text, encoding='utf-8'))

    def __exit__(self, exc_type, exc, tb) -> None:
        """Rename every staged file to its final name (clean exit) or discard them all."""
        if exc_type is not None:
            self._discard()
            return
        try:
            for name, staged in self._staged.items():
                final = self.folder / name
                try:
                    os.replace(staged, final)
                except OSError as err:
                    raise OutputError(final, err) from err
                self.written.append(final)
        finally:
            self._discard()

    def _discard(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
