"""A node started by hand takes only its own run's messages (parameter run_id)."""

import pytest

from graph_harness import DEFAULT_PARAMS, IRREGULAR, overrides, spin_until

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('mine', ['', 'bench-1'])
def test_governor_answers_only_states_of_its_run(ros_context, mine):
    """
    The governor's first step comes from the StageState of tick 0: a foreign one is counted
    and ignored; the node's own (default '' or -p run_id) is answered, with its run id.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_msgs.msg import CoarseReference, StageState

    extra = {'run_id': mine} if mine else {}
    governor = GovernorNode(parameter_overrides=overrides(DEFAULT_PARAMS, IRREGULAR, **extra),
                            context=ros_context)
    probe = rclpy.create_node('probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(governor)
    executor.add_node(probe)
    refs = []
    probe.create_subscription(CoarseReference, topics.COARSE_REF, refs.append,
                              qos_for(topics.COARSE_REF))
    states = probe.create_publisher(StageState, topics.STATE, qos_for(topics.STATE))
    try:
        assert spin_until(executor, lambda: states.get_subscription_count() > 0 and
                          governor.coarse_ref_pub.get_subscription_count() > 0, 10.0)
        states.publish(StageState(step=0, run_id='someone-else'))
        assert spin_until(executor, lambda: governor.run.foreign_total == 1, 5.0)
        executor.spin_once(timeout_sec=0.2)
        assert refs == [] and governor.next_k == 0
        states.publish(StageState(step=0, run_id=mine))
        assert spin_until(executor, lambda: len(refs) >= 1, 5.0)
        assert {r.run_id for r in refs} == {mine}
        assert governor.run.foreign == {topics.STATE: 1}
    finally:
        executor.shutdown()
        governor.destroy_node()
        probe.destroy_node()


def test_run_id_comes_from_the_environment_when_not_given(ros_context, monkeypatch):
    from dualstage_common.run_scope import RUN_ID_ENV
    from dualstage_mpc.mpc_node import MpcNode
    monkeypatch.setenv(RUN_ID_ENV, 'shell-run-7')
    mpc = MpcNode(parameter_overrides=overrides(DEFAULT_PARAMS, IRREGULAR), context=ros_context)
    try:
        assert mpc.run.run_id == 'shell-run-7'
    finally:
        mpc.destroy_node()
