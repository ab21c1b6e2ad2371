"""The sim node publishes one TargetArrival per target as it happens, and gates its start on it."""

import numpy as np
import pytest

from graph_harness import DEFAULT_PARAMS, overrides, spin_until

pytestmark = pytest.mark.ros

RUN_ID = 'arrivals-1'
# file rows: 0 the start, 1 a 1 mm move in x, 2 never reached by ref
TARGETS_M = [(0.0, 0.0), (0.001, 0.0), (0.001, 0.002)]
REST_TICKS = 5        # ref rests on target 0 for ticks 0-4
MOVE_TICKS = 10       # then ramps to target 1 over 10 ticks (100 um per tick, far outside band)
ARRIVAL_TICK = REST_TICKS + MOVE_TICKS     # ref exactly on target 1 from this tick on
TICKS = ARRIVAL_TICK + 6


def pattern_file(tmp_path):
    path = tmp_path / 'three.csv'
    path.write_text('x,y\n' + ''.join(f'{x},{y}\n' for x, y in TARGETS_M))
    return path


def ref_path():
    """Return ref positions per tick (x, y) [m]: rest on target 0, ramp, rest on target 1."""
    p0, p1 = np.array(TARGETS_M[0]), np.array(TARGETS_M[1])
    ref = [p0] * REST_TICKS
    ref += [p0 + (p1 - p0) * k / MOVE_TICKS for k in range(MOVE_TICKS)]
    ref += [p1] * (TICKS - len(ref))            # exactly on target 1 from ARRIVAL_TICK on
    return np.array(ref)


def make_sim(tmp_path, context, **params):
    """Return a SimNode on the three-target pattern in context (run RUN_ID)."""
    from dualstage_sim.sim_node import SimNode
    ov = overrides(DEFAULT_PARAMS, pattern_file(tmp_path), run_id=RUN_ID, **params)
    return SimNode(parameter_overrides=ov, context=context)


def test_the_sim_publishes_each_arrival_at_its_tick_from_ref_and_the_plants(tmp_path, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import FineReference, TargetArrival

    sim = make_sim(tmp_path, ros_context)
    camera = rclpy.create_node('camera', context=ros_context)
    got = []
    camera.create_subscription(TargetArrival, topics.ARRIVALS, got.append,
                               qos_for(topics.ARRIVALS))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sim)
    executor.add_node(camera)
    assert spin_until(executor, lambda: sim.arrivals_pub.get_subscription_count() == 1)

    ref = ref_path()
    plants = sim.supervisor.plants
    tf_ns = round(sim.plant_cfg.timing.tf_s * 1e9)
    settled_at = {}                 # visit index -> tick whose state settled it
    for i in range(TICKS):
        # the governor's samples come a little ahead of the states, as in a run
        sim.on_ref(FineReference(run_id=RUN_ID, step=i, position_m=ref[i].tolist()))
        before = len(got)
        assert plants.tick == i
        sim.publish_state()         # the beam of tick i: the plants at rest on target 0
        assert spin_until(executor, lambda: len(got) >= before + (i in (0, ARRIVAL_TICK)), 10.0)
        for m in got[before:]:
            settled_at[m.visit_index] = i
        plants.advance((0.0, 0.0), (0.0, 0.0))     # no torque, fine stage neutral
    assert settled_at == {0: 0, 1: ARRIVAL_TICK}   # each at its own tick, none late
    sim.run_ended()                 # the end of the run: target 2 was never in band
    executor.spin_once(timeout_sec=0.2)

    assert [(m.target_index, m.visit_index, m.tick) for m in got] == [
        (0, 0, 0), (1, 1, ARRIVAL_TICK)]
    assert all(m.run_id == RUN_ID for m in got)
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got] == [
        0, ARRIVAL_TICK * tf_ns]
    # the beam error is the plants' own: the beam stayed on target 0, 1 mm short of target 1
    assert (got[0].beam_error_x_m, got[0].beam_error_y_m, got[0].reached) == (0.0, 0.0, True)
    assert got[1].beam_error_x_m == pytest.approx(0.001, abs=1e-15)
    assert got[1].beam_error_y_m == 0.0 and got[1].reached is False
    executor.shutdown()
    camera.destroy_node()
    sim.destroy_node()


def test_the_start_gate_waits_for_the_recorder_on_the_arrivals_too(tmp_path, ros_context):
    # volatile topics: target 0 arrives at tick 0, so a recorder seen on the state but not
    # yet matched on the arrivals is still waited for, by name
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import StageState, TargetArrival

    sim = make_sim(tmp_path, ros_context, **{'sim.start_nodes': 'recorder',
                                             'sim.start_subscribers': 1})
    recorder = rclpy.create_node('recorder', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sim)
    executor.add_node(recorder)
    assert sim.start_gate_missing() == ['recorder']
    recorder.create_subscription(StageState, topics.STATE, lambda m: None,
                                 qos_for(topics.STATE))
    assert spin_until(executor, lambda: sim.start_gate_missing() == [
        f'recorder on {topics.ARRIVALS}'])
    camera = rclpy.create_node('camera', context=ros_context)    # a subscriber of another name
    executor.add_node(camera)
    camera.create_subscription(TargetArrival, topics.ARRIVALS, lambda m: None,
                               qos_for(topics.ARRIVALS))
    assert spin_until(executor, lambda: sim.arrivals_pub.get_subscription_count() == 1)
    for _ in range(10):             # still waiting: the camera never stands in for it
        sim.try_start()
        executor.spin_once(timeout_sec=0.01)
    assert sim.start_gate_missing() == [f'recorder on {topics.ARRIVALS}']
    assert not sim.started and sim.supervisor.plants.tick == 0
    recorder.create_subscription(TargetArrival, topics.ARRIVALS, lambda m: None,
                                 qos_for(topics.ARRIVALS))
    assert spin_until(executor, lambda: sim.started)   # the start timer sees it and starts
    assert sim.start_gate_missing() == []
    camera.destroy_node()
    executor.shutdown()
    recorder.destroy_node()
    sim.destroy_node()
