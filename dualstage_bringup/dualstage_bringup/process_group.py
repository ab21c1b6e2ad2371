"""
Child processes of bringup: started in a process group of their own, stopped without orphans.

ROS-free. Every child goes into one process group that is not bringup's (the first child leads
it), so a Ctrl-C in the terminal reaches bringup only and bringup stops the children in the
order it chooses. Stopping escalates per child: SIGINT, then SIGTERM, then SIGKILL, each after
a timeout; a final SIGKILL to the whole group removes anything a child left behind
(grandchildren). On Linux each child also gets PR_SET_PDEATHSIG(SIGTERM): if bringup itself is
killed (SIGKILL, where no cleanup code runs), the kernel sends SIGTERM to every child.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence

DEFAULT_INT_TIMEOUT_S = 5.0
DEFAULT_TERM_TIMEOUT_S = 3.0
DEFAULT_KILL_TIMEOUT_S = 2.0
_POLL_S = 0.02
_CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
_PR_SET_PDEATHSIG = 1
# Signals held back while a child is being started, so that a Ctrl-C cannot land between
# fork and the bookkeeping (which would leave an untracked child); the child unblocks them.
_DEFERRED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _child_preexec(parent_pid: int, sig: Optional[int], nice: int = 0) -> Callable[[], None]:
    """Return the preexec_fn: unblock the deferred signals, PDEATHSIG `sig` (Linux), nice."""
    prctl = None
    if sig is not None:
        import ctypes
        prctl = ctypes.CDLL(None, use_errno=True).prctl

    def preexec() -> None:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _DEFERRED)
        # a shell's background job starts with SIGINT ignored, which the children would
        # inherit (and then only stop at SIGTERM): the stop sequence needs the default
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, nice)
            except OSError:  # not permitted (negative nice without CAP_SYS_NICE): keep 0
                pass
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
            if os.getppid() != parent_pid:  # the parent died before prctl took effect
                os.kill(os.getpid(), int(sig))

    return preexec


@dataclass
class Child:
    """One started process: name, command, Popen handle, log file, how it was stopped."""

    name: str
    argv: List[str]
    popen: subprocess.Popen
    log_path: Optional[Path]
    pgid: int
    started_at: float = field(default_factory=time.monotonic)
    signals_sent: List[str] = field(default_factory=list)
    exited_at: Optional[float] = None  # time.monotonic() when the exit was first seen
    cpu_s: Optional[float] = None  # last user + system CPU time read (read_cpu_s) [s]

    @property
    def pid(self) -> int:
        """Return the process id."""
        return self.popen.pid

    def _poll(self) -> Optional[int]:
        code = self.popen.poll()
        if code is not None and self.exited_at is None:
            self.exited_at = time.monotonic()
        return code

    @property
    def returncode(self) -> Optional[int]:
        """Return the exit status (negative: killed by that signal), None while running."""
        return self._poll()

    def read_cpu_s(self) -> Optional[float]:
        """
        Return the child's user + system CPU time so far [s] from /proc (Linux), else None.

        The last value read is kept in `cpu_s`, so it survives the child's exit (sample it
        periodically: the CPU spent after the last sample is not seen).
        """
        try:
            with open(f'/proc/{self.pid}/stat', 'rb') as stream:
                fields = stream.read().rsplit(b')', 1)[1].split()
        except (OSError, IndexError):
            return None
        # fields[11], fields[12]: utime, stime (stat fields 14, 15) in clock ticks
        self.cpu_s = (int(fields[11]) + int(fields[12])) / _CLK_TCK
        return self.cpu_s

    @property
    def running(self) -> bool:
        """Return True while the process has not exited."""
        return self._poll() is None

    @property
    def stopped_by(self) -> Optional[str]:
        """Return the last signal bringup sent before the child exited, or None."""
        return self.signals_sent[-1] if self.signals_sent else None

    def tail(self, lines: int = 20) -> List[str]:
        """Return the last `lines` lines of the child's log (empty without a log)."""
        if self.log_path is None or not self.log_path.is_file():
            return []
        with open(self.log_path, 'r', encoding='utf-8', errors='replace') as stream:
            return [line.rstrip('\n') for line in deque(stream, maxlen=lines)]

    def describe_exit(self) -> str:
        """Return e.g. 'exit 0', 'exit 3' or 'killed by SIGKILL'."""
        code = self.returncode
        if code is None:
            return 'running'
        if code < 0:
            try:
                return f'killed by {signal.Signals(-code).name}'
            except ValueError:
                return f'killed by signal {-code}'
        return f'exit {code}'


class ProcessGroup:
    """
    Start children in one process group of their own; stop them all, never leaving orphans.

    Usable as a context manager: leaving the block stops every child that still runs.
    """

    def __init__(self, log_dir: Optional[os.PathLike | str] = None, *,
                 death_signal: Optional[int] = signal.SIGTERM) -> None:
        self.log_dir = Path(log_dir) if log_dir is not None else None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.death_signal = death_signal if sys.platform.startswith('linux') else None
        self.children: List[Child] = []
        self.pgids: List[int] = []

    # -- start ------------------------------------------------------------------------------
    def start(self, name: str, argv: Sequence[str], *, env: Optional[Mapping[str, str]] = None,
              cwd: Optional[os.PathLike | str] = None, nice: int = 0) -> Child:
        """
        Start `argv` as child `name`, stdout and stderr to <log_dir>/<name>.log.

        nice: the child's scheduling niceness (setpriority before exec; its threads inherit
        it); negative values need CAP_SYS_NICE and are silently dropped without it.
        """
        if any(c.name == name for c in self.children):
            raise ValueError(f'a child named {name!r} was already started')
        log_path = self.log_dir / f'{name}.log' if self.log_dir is not None else None
        out = open(log_path, 'wb') if log_path is not None else subprocess.DEVNULL
        preexec = _child_preexec(os.getpid(), self.death_signal, nice)
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _DEFERRED)
        try:
            popen = None
            if self.pgids:
                try:
                    popen = self._popen(argv, out, env, cwd, preexec, self.pgids[-1])
                except (OSError, subprocess.SubprocessError):
                    popen = None  # the group is gone (every member exited): lead a new one
            if popen is None:
                popen = self._popen(argv, out, env, cwd, preexec, 0)
                self.pgids.append(popen.pid)
            child = Child(name, list(argv), popen, log_path, self.pgids[-1])
            self.children.append(child)
        finally:
            if log_path is not None:
                out.close()
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # pending signals land now
        return child

    @staticmethod
    def _popen(argv, out, env, cwd, preexec, pgid) -> subprocess.Popen:
        return subprocess.Popen(
            list(argv), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
            env=None if env is None else dict(env), cwd=cwd, close_fds=True,
            process_group=pgid, preexec_fn=preexec)

    # -- watch ------------------------------------------------------------------------------
    def child(self, name: str) -> Child:
        """Return the child called `name`."""
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def running(self) -> List[Child]:
        """Return the children that have not exited."""
        return [c for c in self.children if c.running]

    def exited(self) -> List[Child]:
        """Return the children that have exited."""
        return [c for c in self.children if not c.running]

    # -- stop -------------------------------------------------------------------------------
    @staticmethod
    def _signal(child: Child, sig: int) -> None:
        if child.running:
            try:
                os.kill(child.pid, sig)
                child.signals_sent.append(signal.Signals(sig).name)
            except ProcessLookupError:
                pass

    @staticmethod
    def _wait(children: Iterable[Child], timeout_s: float,
              hurry: Optional[Callable[[], bool]] = None) -> bool:
        """Wait until every child exited or the timeout; return True if all exited."""
        deadline = time.monotonic() + timeout_s
        children = list(children)
        while True:
            if all(not c.running for c in children):
                return True
            if time.monotonic() >= deadline or (hurry is not None and hurry()):
                return False
            time.sleep(_POLL_S)

    def stop(self, stages: Optional[Sequence[Sequence[str]]] = None, *,
             int_timeout_s: float = DEFAULT_INT_TIMEOUT_S,
             term_timeout_s: float = DEFAULT_TERM_TIMEOUT_S,
             kill_timeout_s: float = DEFAULT_KILL_TIMEOUT_S,
             hurry: Optional[Callable[[], bool]] = None) -> Dict[str, int]:
        """
        Stop every child; return name -> exit status.

        stages: names stopped together, one stage after the other (children not named are
        stopped in a last stage); default: all at once. Each stage gets SIGINT, after
        int_timeout_s SIGTERM, after term_timeout_s SIGKILL. `hurry()` returning True (e.g.
        a second Ctrl-C) skips the remaining waits straight to SIGKILL. Finally the process
        groups get SIGKILL, for anything the children left behind.
        """
        named = [list(s) for s in (stages or [])]
        listed = {n for s in named for n in s}
        rest = [c.name for c in self.children if c.name not in listed]
        if rest:
            named.append(rest)
        for stage in named:
            members = [c for c in self.children if c.name in stage]
            for sig, timeout in ((signal.SIGINT, int_timeout_s),
                                 (signal.SIGTERM, term_timeout_s),
                                 (signal.SIGKILL, kill_timeout_s)):
                alive = [c for c in members if c.running]
                if not alive:
                    break
                if hurry is not None and hurry() and sig != signal.SIGKILL:
                    continue
                for c in alive:
                    self._signal(c, sig)
                self._wait(alive, timeout, None if sig == signal.SIGKILL else hurry)
        self.kill_groups()
        for c in self.children:
            try:
                c.popen.wait(timeout=kill_timeout_s)
            except subprocess.TimeoutExpired:
                pass
        return {c.name: c.returncode for c in self.children}

    def stop_some(self, names: Sequence[str], *, int_timeout_s: float = DEFAULT_INT_TIMEOUT_S,
                  term_timeout_s: float = DEFAULT_TERM_TIMEOUT_S,
                  kill_timeout_s: float = DEFAULT_KILL_TIMEOUT_S,
                  hurry: Optional[Callable[[], bool]] = None) -> None:
        """Stop only the children named (SIGINT, SIGTERM, SIGKILL); the others keep running."""
        members = [c for c in self.children if c.name in names]
        for sig, timeout in ((signal.SIGINT, int_timeout_s), (signal.SIGTERM, term_timeout_s),
                             (signal.SIGKILL, kill_timeout_s)):
            alive = [c for c in members if c.running]
            if not alive:
                return
            if hurry is not None and hurry() and sig != signal.SIGKILL:
                continue
            for c in alive:
                self._signal(c, sig)
            self._wait(alive, timeout, None if sig == signal.SIGKILL else hurry)

    def kill_groups(self) -> None:
        """Send SIGKILL to every process group the children were started in."""
        for pgid in self.pgids:
            try:
                os.killpg(pgid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def __enter__(self) -> 'ProcessGroup':
        """Return self."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Stop every child, also when the block raised (Ctrl-C included)."""
        self.stop()
