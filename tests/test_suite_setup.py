"""The test suite's own setup (tests/conftest.py): xdist grouping and one ROS domain each."""

from pathlib import Path
import subprocess
import sys
from types import SimpleNamespace

import pytest

from conftest import (CHEAP_SHARED_FIXTURES, COSTS_FILE, DEFAULT_COST_S, estimated_cost_s,
                      load_costs, order_by_cost, shares_an_expensive_fixture)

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


class FakeMark(SimpleNamespace):
    """A marker as item.iter_markers() yields it."""


class FakeTest:
    """The parts of a pytest item that order_by_cost reads."""

    def __init__(self, nodeid, *marks, group=None):
        self.nodeid = nodeid
        self.marks = [FakeMark(name=m, args=()) for m in marks]
        if group is not None:
            self.marks.append(FakeMark(name='xdist_group', args=(group,)))

    def iter_markers(self):
        return iter(self.marks)

    def get_closest_marker(self, name):
        return next((m for m in self.marks if m.name == name), None)

    def __repr__(self):
        return self.nodeid


def test_longest_work_units_go_first_and_a_group_stays_together_in_its_order():
    items = [FakeTest('a.py::quick'), FakeTest('b.py::one', group='b'),
             FakeTest('c.py::graph', 'ros', 'process'), FakeTest('b.py::two', group='b'),
             FakeTest('d.py::measured'), FakeTest('e.py::quick')]
    costs = {'b.py::one': 4.0, 'b.py::two': 4.0, 'd.py::measured': 30.0}
    order_by_cost(items, costs)
    # d (30 s measured) > c (20 s: a graph of processes, unmeasured) > group b (8 s) > the
    # quick ones, which keep their collection order
    assert [i.nodeid for i in items] == ['d.py::measured', 'c.py::graph', 'b.py::one',
                                         'b.py::two', 'a.py::quick', 'e.py::quick']
    assert estimated_cost_s(FakeTest('x.py::t', 'slow'), {}) == 5.0
    assert estimated_cost_s(FakeTest('x.py::t'), {}) == DEFAULT_COST_S


def test_costs_file_reads_back_and_a_broken_one_is_no_costs(tmp_path):
    assert load_costs(tmp_path / 'missing.json') == {}
    (tmp_path / 'bad.json').write_text('{"seconds": ')
    assert load_costs(tmp_path / 'bad.json') == {}
    (tmp_path / 'ok.json').write_text('{"seconds": {"t.py::a": 2, "t.py::b": "x"}}')
    assert load_costs(tmp_path / 'ok.json') == {'t.py::a': 2.0}
    shipped = load_costs(COSTS_FILE)
    assert shipped and all(k.startswith('tests/test_') and '::' in k for k in shipped)


def test_this_sessions_items_run_longest_unit_first(request):
    """
    In this session (make test: every test) each group's tests are consecutive and the tests
    on their own come longest first (a -k/-m selection drops tests of a group, not order).
    """
    from conftest import work_unit
    costs = load_costs()
    units = [work_unit(item) for item in request.session.items]
    seen, previous = set(), None
    for unit in units:
        if unit != previous:
            assert unit not in seen, f'the tests of {unit} are split up'
            seen.add(unit)
        previous = unit
    alone = [estimated_cost_s(item, costs) for item in request.session.items
             if not work_unit(item).startswith('@')]
    assert alone == sorted(alone, reverse=True)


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
