"""
Faults in the node graph (one executor, lockstep): a node gone mid-run, a lossy transport,
duplicated and out-of-order messages. Each ends in the documented safe state (docs/operations.md, "What
happens when") with every limit of both stages respected.
"""

import time

import numpy as np
import pytest

from dualstage_common import topics
from dualstage_common.run_outcome import RunEnd
from graph_harness import DEFAULT_PARAMS, IRREGULAR, run_graph_in_process

pytestmark = pytest.mark.ros

KILL_TICK = 310             # 0.31 s into the irregular pattern (2,325 ticks): both stages are
                            # moving on both axes, 10 ticks into a period (as 1510 was, with
                            # 1,200 more ticks before the fault: issue 17.4, suite time)
# Wall-clock timeouts, chosen so that the order of detection holds on a loaded machine (the
# graph runs in one executor; a busy machine delays any callback): a live node is never
# declared silent unless this process stalls for WATCHDOG_S (4 s; 0.4 s was seen to pass
# under load, when the sim took the live mpc of a governor-killed run for dead), and the mpc's
# and fine node's own timeouts for a missing reference fire WATCHDOG_S - REF_TIMEOUT_S = 3.6 s
# before the sim's, so that their safe actions (shifted plan, reference hold) are in place
# when the sim declares the governor silent. Each kill test waits WATCHDOG_S once.
WATCHDOG_S = 4.0            # sim.lockstep_timeout_s used here (wall)
REF_TIMEOUT_S = 0.4         # mpc. and fine_pid.ref_timeout_s: 10x shorter than the sim's, as
                            # in config/default.yaml (0.5 s against 2 s)
LOSSY_REF_TIMEOUT_S = 0.3   # lossy test: a horizon arrives a period before it is needed, so
                            # only a lost one waits this long (the run waits it per loss)


@pytest.fixture
def rclpy_context():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture(scope='module')
def plant():
    from dualstage_sim.scenario import Scenario
    return Scenario.from_yaml(DEFAULT_PARAMS).plant


def killer(name: str, at_tick: int, log: dict):
    """Return a hook that removes node `name` from the executor at tick at_tick (a crash)."""
    def hook(sim, nodes, executor):
        node = nodes[name]
        if not getattr(node, 'killed', False) and sim.plants.tick >= at_tick:
            executor.remove_node(node)
            node.destroy_node()
            node.killed = True
            log['tick'] = sim.plants.tick
            log['wall'] = time.perf_counter()
    return hook


def states_of(received):
    return [m for t, m in received if t == topics.STATE]


def assert_within_limits(plant, received, fault_tick):
    """
    Every limit over the whole run, and the fine plant's own acceleration over the safe stop.

    Before the fault the fine acceleration limit is checked on the fine target, as the metrics
    do (the ZOH position command makes the plant's own acceleration at a tick instant exceed
    the target's: README, known limitations); the safe stop's inputs are the sim's, so there
    the plant's own acceleration must stay within a_max,f.
    """
    from dualstage_sim.recording import state_limit_ratios
    ratios = state_limit_ratios(plant, received)
    during = state_limit_ratios(plant, [(t, m) for t, m in received
                                        if t == topics.STATE and m.step > fault_tick])
    ratios['fine_accel'] = during['fine_accel']
    assert all(0.0 <= v <= 1.0 for v in ratios.values()), repr(ratios)
    return ratios


def assert_at_rest(states):
    last = max(states, key=lambda m: m.step)
    assert abs(last.coarse_vel_x_mps) <= 1e-6 and abs(last.coarse_vel_y_mps) <= 1e-6
    return last


def events_of(received, kind):
    return [m for t, m in received if t == topics.EVENTS and m.kind == kind]


def run_with_kill(name, nodes_out, **extra):
    # The SingleThreadedExecutor: a node removed from rclpy's EventsExecutor (the harness's
    # default) still has its queued events run, on its destroyed handles (InvalidHandle)
    log: dict = {}
    sim, received, _ = run_graph_in_process(
        DEFAULT_PARAMS, IRREGULAR, timeout_s=300, hook=killer(name, KILL_TICK, log),
        executor_kind='single', nodes_out=nodes_out, **{'sim.lockstep_timeout_s': WATCHDOG_S,
                                'mpc.ref_timeout_s': REF_TIMEOUT_S,
                                'fine_pid.ref_timeout_s': REF_TIMEOUT_S}, **extra)
    return sim, received, log


def test_mpc_killed_sim_brakes_coarse_holds_fine_governor_halts(rclpy_context, plant):
    from dualstage_msgs.msg import GovernorEvent, StageState
    from dualstage_sim.safe_stop import Fault, FineAction
    nodes: dict = {}
    sim, received, log = run_with_kill('mpc', nodes)
    nf = plant.timing.nf
    # detected at the first period start without its torque, after the lockstep watchdog
    assert sim.fault == Fault.COARSE_CMD and sim.fine_action == FineAction.HOLD
    assert log['tick'] <= sim.fault_tick <= (log['tick'] // nf + 1) * nf
    assert sim.fault_tick % nf == 0
    assert 'mpc silent' in sim.status and sim.status.startswith('safe stop')
    assert 'both stages at rest' in sim.status and sim.exit_code == RunEnd.SAFE_STOP
    states = states_of(received)
    after = [s for s in states if s.step > sim.fault_tick]
    assert after and all(s.fault == StageState.FAULT_COARSE_CMD for s in after)
    # the fine command is held from the fault on; the coarse stage brakes to rest
    held = {(s.applied_fine_u_x_m, s.applied_fine_u_y_m) for s in after}
    assert len(held) == 1
    assert_at_rest(states)
    assert_within_limits(plant, received, sim.fault_tick)
    # the governor halted: one HALTED event, nothing committed beyond what it had published
    assert len(events_of(received, GovernorEvent.KIND_HALTED)) == 1
    last_ref_step = max(m.step for t, m in received if t == topics.COARSE_REF)
    assert last_ref_step <= sim.fault_tick // nf + 1
    aborted = events_of(received, GovernorEvent.KIND_ABORTED)
    assert len(aborted) == 1 and 'mpc silent' in aborted[0].cause


def test_governor_killed_fine_holds_reference_coarse_brakes(rclpy_context, plant):
    from dualstage_msgs.msg import StageState
    from dualstage_sim.safe_stop import Fault, FineAction
    nodes: dict = {}
    sim, received, log = run_with_kill('governor', nodes)
    nf = plant.timing.nf
    assert sim.fault == Fault.GOVERNOR and sim.fine_action == FineAction.TRACK
    # the governor publishes one period ahead: it is missed two period starts later at most
    assert log['tick'] < sim.fault_tick <= (log['tick'] // nf + 2) * nf
    assert 'governor silent' in sim.status and sim.exit_code == RunEnd.SAFE_STOP
    fine = nodes['fine']
    assert fine.hold is not None and fine.hold.at_rest
    states = states_of(received)
    last = assert_at_rest(states)
    assert all(s.fault == StageState.FAULT_GOVERNOR for s in states if s.step > sim.fault_tick)
    # the beam rests on the held reference (the fine loop kept tracking it)
    held = fine.hold.pos_m
    assert abs(last.beam_x_m - held[0]) < 1e-4 and abs(last.beam_y_m - held[1]) < 1e-4
    assert_within_limits(plant, received, sim.fault_tick)


def test_fine_killed_fine_goes_to_neutral_coarse_brakes(rclpy_context, plant):
    from dualstage_sim.safe_stop import Fault, FineAction
    nodes: dict = {}
    sim, received, log = run_with_kill('fine', nodes)
    assert sim.fault == Fault.FINE_CMD and sim.fine_action == FineAction.NEUTRAL
    assert sim.fault_tick == log['tick']          # the very tick it stopped answering
    assert 'fine silent' in sim.status and 'both stages at rest' in sim.status
    assert sim.exit_code == RunEnd.SAFE_STOP
    states = states_of(received)
    last = assert_at_rest(states)
    before = [s for s in states if s.step == sim.fault_tick][0]
    assert abs(before.applied_fine_u_x_m) + abs(before.applied_fine_u_y_m) > 1e-5
    assert last.applied_fine_u_x_m == 0.0 and last.applied_fine_u_y_m == 0.0
    assert abs(last.fine_pos_x_m) < 1e-6 and abs(last.fine_pos_y_m) < 1e-6
    assert_within_limits(plant, received, sim.fault_tick)


LOSSY_SEED = 7
# What Relay(drop_share=0.10, seed=LOSSY_SEED) drops, by step, on any machine: the horizons of
# these coarse steps, and the first copy of these period-start states (of the 94 periods)
LOSSY_DROPPED_REFS = [15, 28, 55, 56, 73, 86, 88, 93]
LOSSY_DROPPED_PERIOD_STATES = [25, 175, 475, 525, 1125, 1525, 2025, 2175, 2325]


def test_the_lossy_relay_drops_the_same_messages_whatever_their_interleaving():
    # a shared random stream made the lost horizons depend on how states and horizons
    # interleave and how many states the sim re-sent (4 of 95 lost, once, under load)
    from types import SimpleNamespace

    from fault_relays import Relay
    relay = SimpleNamespace(seed=LOSSY_SEED)
    refs = [k for k in range(1, 95) if Relay.draw(relay, topics.COARSE_REF, k, 0) < 0.10]
    assert refs == LOSSY_DROPPED_REFS
    backwards = [k for k in reversed(range(1, 95))
                 if Relay.draw(relay, topics.COARSE_REF, k, 0) < 0.10]
    assert backwards[::-1] == refs
    periods = [i for i in range(0, 94 * 25, 25) if Relay.draw(relay, topics.STATE, i, 0) < 0.10]
    assert periods == LOSSY_DROPPED_PERIOD_STATES
    # a re-sent copy gets a draw of its own
    assert Relay.draw(relay, topics.STATE, 25, 1) != Relay.draw(relay, topics.STATE, 25, 0)


def test_lossy_coarse_ref_and_state_to_mpc(rclpy_context, plant):
    # 10 % of the MPC's coarse_ref and state messages are lost (not the first horizon,
    # without which no MPC can start): lost horizons get the shifted plan, lost states are
    # re-delivered by the sim; the run still finishes within every limit. Which ones are
    # lost depends on the seed alone (LOSSY_DROPPED_REFS), not on the machine's load.
    from dualstage_msgs.msg import CoarseCommand
    from fault_relays import Relay, remap_args
    wanted = [topics.COARSE_REF, topics.STATE]
    relay: list = []

    def make():
        relay.append(Relay('mpc', wanted, drop_share=0.10, seed=LOSSY_SEED,
                           keep=lambda t, m: t == topics.COARSE_REF and m.step == 0))
        return relay

    nodes: dict = {}
    sim, received, _ = run_graph_in_process(
        DEFAULT_PARAMS, IRREGULAR, timeout_s=300, node_args={'mpc': remap_args('mpc', wanted)},
        make_extra_nodes=make, nodes_out=nodes,
        **{'sim.resend_after_s': 0.05, 'mpc.ref_timeout_s': LOSSY_REF_TIMEOUT_S,
           'sim.lockstep_timeout_s': WATCHDOG_S})
    r = relay[0]
    nf = plant.timing.nf
    dropped_refs = r.counts[topics.COARSE_REF]['dropped']
    dropped_period_states = [i for i in r.dropped_steps[topics.STATE] if i % nf == 0]
    assert dropped_refs >= 5 and dropped_period_states, r.counts
    assert sim.status == 'finished' and sim.exit_code == RunEnd.FINISHED == 0
    mpc = nodes['mpc']
    # every lost horizon was answered by the safe action, and nothing else was
    # (by step: a command is published again when the sim re-sends the state it answers)
    no_ref = {m.step for t, m in received if t == topics.COARSE_CMD
              and m.status_x == CoarseCommand.STATUS_NO_REFERENCE}
    # a horizon dropped after the MPC's last solved step is never waited for (the run ended
    # first: the governor publishes a period ahead); every other one is a lost horizon
    last_solved = max(m.step for t, m in received if t == topics.COARSE_CMD)
    awaited = [k for k in r.dropped_steps[topics.COARSE_REF] if k <= last_solved]
    assert mpc.lost_refs == len(awaited) == len(no_ref)
    assert dropped_refs - len(awaited) <= 2
    assert sim.resent >= 1
    from dualstage_sim.recording import trajectory_from_messages
    from dualstage_sim.metrics import compute_metrics, RATIO_KEYS
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(IRREGULAR)
    metrics = compute_metrics(trajectory_from_messages(scenario, pattern, received))
    assert metrics['points_reached'] == metrics['points_total']
    assert all(metrics[k] <= 1.0 for k in RATIO_KEYS), metrics


def test_duplicated_and_out_of_order_messages_are_ignored_and_counted(rclpy_context):
    # Every 7th message to the MPC and the fine node is sent twice, every 11th is followed by
    # a stale one (30 messages old). The run must be the clean run, number for number, and
    # each node must have ignored exactly the copies it was sent.
    from fault_relays import Relay, remap_args
    from test_graph_lockstep import compare
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    mpc_in = [topics.COARSE_REF, topics.STATE]
    fine_in = [topics.REF, topics.STATE]
    relays: dict = {}

    def make():
        relays['mpc'] = Relay('mpc', mpc_in, duplicate_every=7, replay_every=11)
        relays['fine'] = Relay('fine', fine_in, duplicate_every=7, replay_every=11)
        return list(relays.values())

    nodes: dict = {}
    sim, received, _ = run_graph_in_process(
        DEFAULT_PARAMS, IRREGULAR, timeout_s=300, make_extra_nodes=make, nodes_out=nodes,
        node_args={'mpc': remap_args('mpc', mpc_in), 'fine': remap_args('fine', fine_in)})
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(IRREGULAR)
    compare(scenario, pattern, run(scenario, pattern, progress=False), sim, received)
    for name in ('mpc', 'fine'):
        counts = relays[name].counts
        copies = sum(c['injected'] + c['upstream_repeats'] for c in counts.values())
        assert sum(c['injected'] for c in counts.values()) > 100
        assert nodes[name].ignored == copies, (name, counts)


def test_a_node_missing_at_the_start_ends_the_run_unstarted(rclpy_context):
    # The mpc died before the start: the sim never gets its listeners, and says so in time.
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from dualstage_sim.sim_node import SimNode
    from graph_harness import overrides
    ov = overrides(DEFAULT_PARAMS, IRREGULAR)
    sim = SimNode(parameter_overrides=ov + [Parameter('sim.start_subscribers', value=3),
                                            Parameter('sim.start_timeout_s', value=0.3)])
    executor = SingleThreadedExecutor()
    executor.add_node(sim)
    t0 = time.perf_counter()
    # 120 s only guards against a hang: sim.done says the sim ended the run itself
    sim.spin(executor, lambda: time.perf_counter() - t0 > 120)
    assert sim.done and not sim.started and sim.plants.tick == 0
    assert sim.status.startswith('aborted: governor, mpc, fine not subscribed')
    assert sim.exit_code == RunEnd.NOT_STARTED
    executor.shutdown()
    sim.destroy_node()
