"""One graph per ROS domain (dualstage_bringup.domain): locks, the graph probe, auto."""

import os
import random
import subprocess
import sys
import time

import pytest

from dualstage_bringup import domain
from dualstage_bringup.domain import DomainBusy, parse_domain, take_domain


@pytest.fixture(autouse=True)
def private_locks(tmp_path, monkeypatch):
    """Lock files of this test only (not the machine's)."""
    monkeypatch.setattr(domain.tempfile, 'gettempdir', lambda: str(tmp_path))


def empty(domain_id, env):
    return {'domain': domain_id, 'nodes': [], 'dualstage_topics': []}


def test_parse_domain():
    assert parse_domain('auto') is None and parse_domain('7') == 7
    assert domain.current_domain({}) == 0 and domain.current_domain({'ROS_DOMAIN_ID': '12'}) == 12
    for bad in ('x', '-1', '102', '1.5'):
        with pytest.raises(ValueError, match='--domain-id'):
            parse_domain(bad)


def test_a_domain_held_by_another_bringup_is_refused_with_the_remedy():
    lease = take_domain(5, {}, probe=empty)
    try:
        with pytest.raises(DomainBusy) as caught:
            take_domain(5, {}, probe=empty)
        text = str(caught.value)
        assert 'ROS_DOMAIN_ID 5' in text and f'pid {os.getpid()}' in text
        assert '--domain-id auto' in text
    finally:
        lease.release()
    take_domain(5, {}, probe=empty).release()   # free again once released


def test_a_domain_with_a_dualstage_graph_is_refused_and_left_unlocked():
    def busy(domain_id, env):
        return {'domain': domain_id, 'nodes': ['/governor', '/sim'],
                'dualstage_topics': ['/dualstage/state']}

    with pytest.raises(DomainBusy) as caught:
        take_domain(9, {}, probe=busy)
    text = str(caught.value)
    assert 'ROS_DOMAIN_ID 9 already has a dualstage graph' in text
    assert '/governor' in text and '/dualstage/state' in text and '--domain-id N' in text
    take_domain(9, {}, probe=empty).release()


def test_auto_skips_held_and_used_domains():
    order = list(range(1, 102))
    random.Random(3).shuffle(order)
    held = take_domain(order[0], {}, probe=empty)

    def probe(domain_id, env):
        seen = empty(domain_id, env)
        if domain_id == order[1]:
            seen['nodes'] = ['/someone_else']    # any node at all: not free for auto
        return seen

    try:
        lease = take_domain(None, {}, probe=probe, rng=random.Random(3))
        assert lease.domain_id == order[2]
        lease.release()
    finally:
        held.release()
    with pytest.raises(DomainBusy, match='no free ROS domain'):
        take_domain(None, {}, probe=lambda d, e: {'nodes': ['/x']}, rng=random.Random(1))


def test_auto_passes_reserved_domains_by_without_probing_them():
    """A reserved domain (a test run's, idle at the moment) is never auto's, probe or not."""
    free = 57
    reservations = [domain.reserve_domain(d) for d in range(1, domain.DOMAIN_MAX + 1)
                    if d != free]
    probed = []

    def probe(domain_id, env):
        probed.append(domain_id)
        return empty(domain_id, env)

    try:
        assert all(r is not None for r in reservations)
        assert domain.is_reserved(3) and not domain.is_reserved(free)
        lease = take_domain(None, {}, probe=probe, rng=random.Random(5))
        assert lease.domain_id == free and probed == [free]
        lease.release()
        # a requested domain is the reserver's own to take (a test run's bringup asks for it)
        take_domain(3, {}, probe=empty).release()
        with pytest.raises(DomainBusy, match='no free ROS domain'):
            take_domain(None, {}, probe=lambda d, e: {'nodes': ['/x']}, rng=random.Random(1))
    finally:
        for reservation in reservations:
            reservation.release()
    assert not domain.is_reserved(3)


def test_reserve_unused_domain_skips_held_ones_and_wraps_around():
    held = [domain.reserve_domain(d) for d in (domain.DOMAIN_MAX, 1, 2)]
    try:
        first = domain.reserve_unused_domain(domain.DOMAIN_MAX)
        assert first.domain_id == 3   # DOMAIN_MAX, 1, 2 held; wraps past DOMAIN_MAX
        assert domain.reserve_domain(3) is None   # held by `first`
        first.release()
        other = domain.reserve_unused_domain(40)
        assert other.domain_id == 40
        other.release()
    finally:
        for reservation in held:
            reservation.release()


@pytest.mark.ros
def test_the_probe_sees_a_live_dualstage_node_and_not_a_dead_one(spare_ros_domain):
    """A real graph probe (own process, as bringup runs it) against a node on a test domain."""
    test_domain = spare_ros_domain   # held by this test process: no other run's graph is on it
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    assert domain.probe_domain(test_domain, env)['dualstage_topics'] == []
    talker = subprocess.Popen([sys.executable, '-c', (
        'import rclpy, time\n'
        'from std_msgs.msg import String\n'
        f'rclpy.init(domain_id={test_domain})\n'
        "node = rclpy.create_node('governor')\n"
        "node.create_publisher(String, '/dualstage/events', 10)\n"
        "print('up', flush=True)\n"
        'time.sleep(60)\n')], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert talker.stdout.readline().strip() == 'up'
        seen = domain.probe_domain(test_domain, env)
        assert '/dualstage/events' in seen['dualstage_topics'], seen
        with pytest.raises(DomainBusy, match=f'ROS_DOMAIN_ID {test_domain} already has'):
            take_domain(test_domain, env)
    finally:
        talker.kill()
        talker.wait()
    time.sleep(0.5)
    assert domain.probe_domain(test_domain, env)['dualstage_topics'] == []
