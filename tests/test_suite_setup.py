"""The test suite's own setup (tests/conftest.py): xdist grouping and one ROS domain each."""

from pathlib import Path
import subprocess
import sys
from types import SimpleNamespace

import pytest

from conftest import CHEAP_SHARED_FIXTURES, shares_an_expensive_fixture

TESTS = Path(__file__).resolve().parent


def fake_item(**scopes):
    """Return an object shaped like a pytest item using fixtures {name: scope}."""
    defs = {name: [SimpleNamespace(scope=scope)] for name, scope in scopes.items()}
    return SimpleNamespace(_fixtureinfo=SimpleNamespace(name2fixturedefs=defs))


def test_an_expensive_module_fixture_groups_its_tests_and_a_cheap_one_does_not():
    assert shares_an_expensive_fixture(fake_item(irregular_run='module', tmp_path='function'))
    assert shares_an_expensive_fixture(fake_item(recording='class'))
    assert not shares_an_expensive_fixture(fake_item(plant='module', scenario='module'))
    assert not shares_an_expensive_fixture(fake_item(tmp_path='function',
                                                     ros_test_environment='session'))
    assert not shares_an_expensive_fixture(SimpleNamespace())   # a doctest-like item
    assert {'plant', 'scenario'} <= CHEAP_SHARED_FIXTURES


def test_every_test_of_an_expensive_shared_fixture_carries_its_module_group(request):
    """This session's items (make test: all of them) are grouped by the rule above."""
    grouped = [item for item in request.session.items
               if item.get_closest_marker('xdist_group') is not None]
    for item in grouped:
        assert item.get_closest_marker('xdist_group').args == (item.module.__name__,)
    for item in request.session.items:
        if shares_an_expensive_fixture(item):
            assert item in grouped, item.nodeid


@pytest.mark.process
def test_two_test_processes_at_once_hold_different_ros_domains():
    """Each xdist worker is a process importing conftest: no two may share a domain id."""
    code = ('import sys; sys.path.insert(0, sys.argv[1]); import conftest; '
            'print(conftest.TEST_DOMAIN_ID, flush=True); sys.stdin.read()')
    procs = [subprocess.Popen([sys.executable, '-c', code, str(TESTS)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True) for _ in range(3)]
    try:
        ids = [p.stdout.readline().strip() for p in procs]   # each holds its lock until EOF
    finally:
        for p in procs:
            p.communicate('')
    assert all(ids) and len(set(ids)) == 3, ids
    from conftest import TEST_DOMAIN_ID
    assert TEST_DOMAIN_ID not in ids
