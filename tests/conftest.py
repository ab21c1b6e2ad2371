"""
Shared test setup.

- The ament_python packages' source trees go first on sys.path, so a test sees an edited core
  without a rebuild; the installed ros2_ws copy serves the `ros2 run`-style lookups.
- A per-run ROS domain id and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keep the graph of one test
  run away from any other run or machine. The id is one no other test run on this host holds
  (a lock file per id in the temp directory, held for the session): two runs at once (CI jobs,
  several checkouts) never share a graph, where a pid-derived id collided 1 time in 101.
- `make test` runs the tests in pytest-xdist workers: each worker is its own process, so each
  holds its own domain id (the lock above) and no two workers share a graph. Tests of a module
  with an expensive module- or class-scoped fixture (one run read by several tests) are kept
  on one worker (`--dist loadgroup`, the module as group), so the fixture still runs once.
- Tests marked `ros` need rclpy and the built workspace (`make test` provides both). Outside
  `make test` they are skipped when rclpy is missing; under `make test`
  (DUALSTAGE_REQUIRE_ROS=1) a missing rclpy fails them instead.
"""

import fcntl
import importlib.util
import os
from pathlib import Path
import sys
import tempfile

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
                   'dualstage_sim', 'dualstage_bag', 'dualstage_bringup')
for pkg in reversed(PYTHON_PACKAGES):
    path = str(ROOT / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

DOMAIN_IDS = 101          # ids 1..101 (Fast DDS allows 0..232 on one host)
_DOMAIN_LOCKS = []       # the open lock file of this run's id (released at exit)


def _unshared_domain_id() -> str:
    """Return a ROS domain id no other test run on this host holds, and hold it."""
    start = os.getpid() % DOMAIN_IDS
    for n in range(DOMAIN_IDS):
        domain_id = 1 + (start + n) % DOMAIN_IDS
        path = Path(tempfile.gettempdir()) / f'dualstage-test-ros-domain-{domain_id}.lock'
        try:
            lock = open(path, 'a')
        except OSError:
            continue
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        _DOMAIN_LOCKS.append(lock)
        return str(domain_id)
    return str(1 + start)   # every id held: share one, as before


TEST_DOMAIN_ID = _unshared_domain_id()


@pytest.fixture(scope='session')
def spare_ros_domain() -> int:
    """Return a second domain id held by this test process (for a graph outside the run's)."""
    return int(_unshared_domain_id())


@pytest.fixture(scope='session', autouse=True)
def ros_test_environment():
    """Give this test run its own ROS domain, discovered on localhost only."""
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    os.environ['ROS_DOMAIN_ID'] = TEST_DOMAIN_ID
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    yield TEST_DOMAIN_ID
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def ros_context():
    """Yield an initialised rclpy context of the test's own; shut it down afterwards."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)

SHARED_SCOPES = ('module', 'class', 'package')
# Module-scoped fixtures that only read a file (milliseconds): computing one on each worker
# costs nothing, so their tests are spread over the workers like any other. Every other
# module-scoped fixture (a closed-loop run, a graph run, a recording) keeps its module's tests
# on one worker, where it runs once.
CHEAP_SHARED_FIXTURES = frozenset({'scenario', 'plant', 'base_cfg', 'model', 'tool',
                                   'foxglove'})


def shares_an_expensive_fixture(item) -> bool:
    """Return True if the test uses a module/class-scoped fixture that is not cheap."""
    info = getattr(item, '_fixtureinfo', None)
    if info is None:
        return False
    return any(d.scope in SHARED_SCOPES and name not in CHEAP_SHARED_FIXTURES
               for name, fixturedefs in info.name2fixturedefs.items() for d in fixturedefs)


def pytest_collection_modifyitems(config, items):
    """Group tests sharing an expensive module fixture; skip `ros` tests without rclpy."""
    for item in items:
        if item.get_closest_marker('xdist_group') is None and shares_an_expensive_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    _skip_ros_without_rclpy(items)


def _skip_ros_without_rclpy(items):
    """Skip `ros` tests when rclpy is missing, unless DUALSTAGE_REQUIRE_ROS=1."""
    if os.environ.get('DUALSTAGE_REQUIRE_ROS') == '1':
        return
    if importlib.util.find_spec('rclpy') is not None:
        return
    skip = pytest.mark.skip(reason='rclpy not importable: run `make test` or source env.sh')
    for item in items:
        if 'ros' in item.keywords:
            item.add_marker(skip)
