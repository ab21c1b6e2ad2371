"""
One graph per ROS domain: pick the run's ROS_DOMAIN_ID and refuse a domain already in use.

ROS-free (the graph is probed in a child process, dualstage_bringup.ros_graph_probe). Two
guards: a lock file per domain on this machine (held for the whole run, so two bringups
started at the same moment cannot both take a domain), and the ROS graph itself (a dualstage
graph started by hand, or on another host when discovery reaches it).

A reservation (`reserve_domain`, a second lock file per domain) is how a process that starts
graphs of its own on a domain keeps `--domain-id auto` off it: a test run holds one for its
session, and its bringups then request that domain by number. Auto passes reserved domains by
without probing them, since a reserved domain may be idle at the moment auto looks.
"""

from __future__ import annotations

from dataclasses import dataclass
import fcntl
import json
import os
from pathlib import Path
import random
import subprocess
import sys
import tempfile
from typing import Callable, Dict, List, Optional

DOMAIN_MIN, DOMAIN_MAX = 0, 101   # ids whose DDS ports are valid on every host (REP 2005)
AUTO_TRIES = 20
PROBE_TIMEOUT_S = 30.0


class DomainBusy(RuntimeError):
    """The domain holds a dualstage graph (or another bringup holds it)."""


@dataclass
class DomainLease:
    """A domain taken (a run's lock) or reserved: its id and the lock file held until release()."""

    domain_id: int
    lock_path: Path
    _fd: Optional[int] = None

    def release(self) -> None:
        """Let the domain go (also done by the kernel when bringup exits)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def parse_domain(text: Optional[str]) -> Optional[int]:
    """Return the id of --domain-id ('auto' -> None); ValueError outside 0..101."""
    if text is None or text == 'auto':
        return None
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f'--domain-id: a number {DOMAIN_MIN}..{DOMAIN_MAX} or auto, '
                         f'got {text!r}') from None
    if not DOMAIN_MIN <= value <= DOMAIN_MAX:
        raise ValueError(f'--domain-id: {DOMAIN_MIN}..{DOMAIN_MAX} or auto, got {value}')
    return value


def current_domain(env: Dict[str, str]) -> int:
    """Return ROS_DOMAIN_ID of env (0 when unset, as ROS 2 does)."""
    return parse_domain(env.get('ROS_DOMAIN_ID', '').strip() or '0')


def lock_path(domain_id: int) -> Path:
    """Return the machine-wide lock file of a domain."""
    return Path(tempfile.gettempdir()) / f'dualstage-ros-domain-{domain_id}.lock'


def _hold_lock(path: Path) -> Optional[int]:
    """Return the fd of path locked exclusively (this pid written in it), or None if held."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f'{os.getpid()}\n'.encode())
    return fd


def try_lock(domain_id: int) -> Optional[DomainLease]:
    """Return a lease if no other bringup on this machine holds the domain, else None."""
    path = lock_path(domain_id)
    fd = _hold_lock(path)
    return None if fd is None else DomainLease(domain_id, path, fd)


def reservation_path(domain_id: int) -> Path:
    """Return the machine-wide reservation lock file of a domain."""
    return Path(tempfile.gettempdir()) / f'dualstage-ros-domain-{domain_id}.reserved'


def reserve_domain(domain_id: int) -> Optional[DomainLease]:
    """Reserve the domain for this process (a lease on its reservation lock); None if held."""
    path = reservation_path(domain_id)
    try:
        fd = _hold_lock(path)
    except OSError:
        return None
    return None if fd is None else DomainLease(domain_id, path, fd)


def is_reserved(domain_id: int) -> bool:
    """Return True if some process (this one included) holds the domain reserved."""
    try:
        fd = os.open(reservation_path(domain_id), os.O_RDONLY)
    except FileNotFoundError:
        return False
    except OSError:
        return True   # unreadable: someone else's, keep off it
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def reserve_unused_domain(first: int) -> Optional[DomainLease]:
    """Reserve the first domain from `first` on (cyclic over 1..DOMAIN_MAX) nobody reserved."""
    count = DOMAIN_MAX   # ids 1..DOMAIN_MAX; 0 is everyone's default and never reserved
    for n in range(count):
        domain_id = 1 + (first - 1 + n) % count
        reservation = reserve_domain(domain_id)
        if reservation is not None:
            return reservation
    return None


def lock_holder(domain_id: int) -> str:
    """Return the pid written in a domain's lock file ('?' if unreadable)."""
    try:
        return lock_path(domain_id).read_text().strip() or '?'
    except OSError:
        return '?'


def probe_domain(domain_id: int, env: Dict[str, str]) -> Dict[str, object]:
    """Return what the graph probe saw on domain_id (nodes, dualstage_topics, or error)."""
    proc = subprocess.run(
        [sys.executable, '-m', 'dualstage_bringup.ros_graph_probe', '--domain',
         str(domain_id)], capture_output=True, text=True, timeout=PROBE_TIMEOUT_S,
        env=dict(env), stdin=subprocess.DEVNULL)
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {'domain': domain_id, 'error': (proc.stderr.strip().splitlines() or
                                               [f'probe exit {proc.returncode}'])[-1]}


def describe(seen: Dict[str, object]) -> str:
    """Return 'nodes a, b; topics /dualstage/x' for a probe result."""
    nodes = ', '.join(seen.get('nodes', [])[:8]) or 'none'
    found = ', '.join(seen.get('dualstage_topics', [])[:4])
    return f'nodes {nodes}; topics {found}'


def take_domain(requested: Optional[int], env: Dict[str, str], *,
                probe: Callable[[int, Dict[str, str]], Dict[str, object]] = probe_domain,
                rng: Optional[random.Random] = None) -> DomainLease:
    """
    Return a lease on the run's domain: `requested`, or with None a free one (auto).

    Raises DomainBusy naming the domain and the remedy. A requested domain is refused if
    another bringup on this machine holds it or its graph has /dualstage topics; auto takes
    the first domain that no process reserved, no bringup holds, and on which no ROS node at
    all is seen.
    """
    if requested is not None:
        lease = try_lock(requested)
        if lease is None:
            raise DomainBusy(f'ROS_DOMAIN_ID {requested} is taken by another bringup on this '
                             f'machine (pid {lock_holder(requested)}); wait for it, or pass '
                             '--domain-id N (another domain) or --domain-id auto')
        seen = probe(requested, env)
        if seen.get('dualstage_topics'):
            lease.release()
            raise DomainBusy(f'ROS_DOMAIN_ID {requested} already has a dualstage graph '
                             f'({describe(seen)}); stop it, or pass --domain-id N (another '
                             'domain) or --domain-id auto (a free one)')
        return lease
    rng = rng or random.Random()
    candidates: List[int] = list(range(max(DOMAIN_MIN, 1), DOMAIN_MAX + 1))
    rng.shuffle(candidates)
    probed = 0
    for domain_id in candidates:
        if probed == AUTO_TRIES:
            break
        if is_reserved(domain_id):
            continue
        lease = try_lock(domain_id)
        if lease is None:
            continue
        probed += 1
        seen = probe(domain_id, env)
        if 'error' not in seen and not seen.get('nodes') and \
                not seen.get('dualstage_topics') and not is_reserved(domain_id):
            return lease
        lease.release()
    raise DomainBusy(f'--domain-id auto: no free ROS domain among {AUTO_TRIES} tried; pass '
                     '--domain-id N')
