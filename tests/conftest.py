"""
Shared test setup.

- The ament_python packages' source trees go first on sys.path, so a test sees an edited core
  without a rebuild; the installed ros2_ws copy serves the `ros2 run`-style lookups.
- A per-run ROS domain id and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keep the graph of one test
  run away from any other run or machine. The id is one no other process on this host holds
  reserved (dualstage_bringup.domain's reservation lock, held for the session): two runs at
  once (CI jobs, several checkouts) never share a graph, where a pid-derived id collided 1
  time in 101, and `--domain-id auto` (bringup, the bench) passes the run's domains by.
- `make test` runs the tests in pytest-xdist workers: each worker is its own process, so each
  holds its own domain id (the reservation above) and no two workers share a graph. Tests of a
  module with an expensive module- or class-scoped fixture (one run read by several tests) are kept
  on one worker (`--dist loadgroup`, the module as group), so the fixture still runs once.
- The work units (a group, or a test on its own) run longest first (`order_by_cost`): costs
  measured in tests/test_costs.json, else an estimate from the test's markers. With
  `--no-loadscope-reorder` (make test) xdist hands the units out in that order, so the last
  minute is short tests on every worker instead of one worker's long tail.
  DUALSTAGE_STORE_COSTS=FILE writes this run's per-test durations (s) to FILE.
- Tests marked `ros` need rclpy and the built workspace (`make test` provides both). Outside
  `make test` they are skipped when rclpy is missing; under `make test`
  (DUALSTAGE_REQUIRE_ROS=1) a missing rclpy fails them instead.
"""

import importlib.util
import json
import os
from pathlib import Path
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
                   'dualstage_sim', 'dualstage_bag', 'dualstage_bringup')
for pkg in reversed(PYTHON_PACKAGES):
    path = str(ROOT / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

# One BLAS thread in the processes the tests start (as make test sets for pytest itself):
# small matrices, and spinning BLAS threads on a busy 2-core machine only cost CPU
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

_DOMAIN_RESERVATIONS = []   # this run's reserved ids (released at exit)


def _unshared_domain_id() -> str:
    """
    Return a ROS domain id no other process on this host holds reserved, and reserve it.

    The reservation (dualstage_bringup.domain) also keeps `bringup --domain-id auto` and the
    bench's graphs off this run's domains: a bench graph on a random id once landed on this
    run's spare domain, and the graph probe test saw its seven topics.
    """
    from dualstage_bringup.domain import DOMAIN_MAX, reserve_unused_domain
    first = 1 + os.getpid() % DOMAIN_MAX
    reservation = reserve_unused_domain(first)
    if reservation is None:
        return str(first)   # every id reserved: share one, as before
    _DOMAIN_RESERVATIONS.append(reservation)
    return str(reservation.domain_id)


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


COSTS_FILE = ROOT / 'tests' / 'test_costs.json'
# Estimated cost (s, under make test's xdist) of a test without a measured one, by marker: a
# graph of node processes, an in-process graph, other processes, a slow core test, the rest.
MARKER_COSTS_S = (({'ros', 'process'}, 20.0), ({'ros'}, 5.0), ({'process'}, 3.0),
                  ({'slow'}, 5.0))
DEFAULT_COST_S = 0.05


def load_costs(path: Path = COSTS_FILE) -> dict[str, float]:
    """Return the measured seconds per test node id of `path` ({} if missing or unreadable)."""
    try:
        costs = json.loads(path.read_text())['seconds']
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return {k: float(v) for k, v in costs.items() if isinstance(v, (int, float))}


def estimated_cost_s(item, costs: dict[str, float]) -> float:
    """Return the test's measured cost, else the estimate of its markers (s)."""
    if item.nodeid in costs:
        return costs[item.nodeid]
    marks = {m.name for m in item.iter_markers()}
    for needs, cost in MARKER_COSTS_S:
        if needs <= marks:
            return cost
    return DEFAULT_COST_S


def work_unit(item) -> str:
    """Return what xdist's loadgroup schedules as one unit: the test's group, or itself."""
    group = item.get_closest_marker('xdist_group')
    return f'@{group.args[0]}' if group is not None and group.args else item.nodeid


def order_by_cost(items, costs: dict[str, float]) -> None:
    """
    Reorder `items` in place: work units by total cost, highest first (ties: collection order).

    The tests of one unit stay together in their collection order, so a module fixture shared
    by a group is still set up once, in one process as under xdist.
    """
    units: dict[str, list] = {}
    for item in items:
        units.setdefault(work_unit(item), []).append(item)
    total = {name: sum(estimated_cost_s(i, costs) for i in members)
             for name, members in units.items()}
    order = sorted(units, key=lambda name: -total[name])   # stable: ties keep their order
    items[:] = [item for name in order for item in units[name]]


def pytest_collection_modifyitems(config, items):
    """Group tests sharing expensive fixtures, longest units first; skip ros without rclpy."""
    for item in items:
        if item.get_closest_marker('xdist_group') is None and shares_an_expensive_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    order_by_cost(items, load_costs())
    _skip_ros_without_rclpy(items)


_MEASURED_S: dict[str, float] = {}


def pytest_runtest_logreport(report):
    """Add up each test's setup, call and teardown time (for DUALSTAGE_STORE_COSTS)."""
    if os.environ.get('DUALSTAGE_STORE_COSTS'):
        _MEASURED_S[report.nodeid] = _MEASURED_S.get(report.nodeid, 0.0) + report.duration


def pytest_sessionfinish(session):
    """Write the measured costs to DUALSTAGE_STORE_COSTS (the controller, or one process)."""
    target = os.environ.get('DUALSTAGE_STORE_COSTS')
    if not target or hasattr(session.config, 'workerinput') or not _MEASURED_S:
        return
    path = Path(target)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps({'seconds': {k: round(v, 2) for k, v in
                                           sorted(_MEASURED_S.items())}}, indent=1) + '\n')
    tmp.replace(path)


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
