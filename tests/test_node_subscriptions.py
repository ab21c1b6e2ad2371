"""
Every subscription of the graph's nodes takes no QoS event (dualstage_common.ros_support.
no_qos_events): taking one while samples are lost can deadlock rmw_fastrtps 8.4.3, freezing
the node beyond SIGTERM (found in the recorder under a flood; docs/operations.md).
"""

import pytest

from graph_harness import DEFAULT_PARAMS, IRREGULAR, overrides

pytestmark = pytest.mark.ros


def test_no_node_of_the_graph_takes_qos_events():
    import rclpy
    from rclpy.context import Context

    from dualstage_fine.fine_node import FineNode
    from dualstage_governor.governor_node import GovernorNode
    from dualstage_mpc.mpc_node import MpcNode
    from dualstage_sim.sim_node import SimNode
    context = Context()
    rclpy.init(context=context)
    ov = overrides(DEFAULT_PARAMS, IRREGULAR)
    nodes = []
    try:
        for cls in (GovernorNode, MpcNode, FineNode, SimNode):
            nodes.append(cls(parameter_overrides=ov, context=context))
        subs = {n.get_name(): list(n.subscriptions) for n in nodes}
        # each node listens to something, and no subscription has an event handler
        assert all(subs.values()), subs
        handlers = {(name, s.topic_name): s.event_handlers for name, ss in subs.items()
                    for s in ss}
        assert all(h == [] for h in handlers.values()), handlers
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
