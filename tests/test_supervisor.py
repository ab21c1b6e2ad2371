"""
The sim's supervisor without ROS (dualstage_sim.supervisor), on a simulated clock.

Every fault path of docs/operations.md "What happens when" that the sim detects: the start gate and its
timeout, the lockstep gate (which commands a tick waits for), duplicates and stale commands,
re-sends, the lockstep timeouts and the realtime watchdogs of mpc, fine and governor, the
safe stop ending at rest or after sim.safe_stop_time_s, realtime pacing, and the RunEnd of
every ending. Time only moves when a test moves it.
"""

from dataclasses import replace
from pathlib import Path

import pytest

from dualstage_common.horizon import EventKind
from dualstage_common.run_outcome import RunEnd
from dualstage_common.start_gate import missing_start_nodes
from dualstage_sim.safe_stop import Fault, FineAction, NeutralRamp
from dualstage_sim.scenario import Scenario
from dualstage_sim.supervisor import LOCKSTEP_POLL_S, MIN_TICK_GAP
from dualstage_sim.supervisor import SimSupervisor, START_POLL_S

DEFAULT = Path(__file__).resolve().parent.parent / 'config' / 'default.yaml'
START_M = (0.01, -0.02)


class Recorder:
    """A SupervisorOutput that keeps what the supervisor published and logged."""

    def __init__(self) -> None:
        self.sup: SimSupervisor | None = None
        self.states: list[tuple[int, Fault, tuple, tuple]] = []
        self.events: list = []
        self.infos: list[str] = []
        self.errors: list[str] = []
        self.ended = 0

    def publish_state(self) -> None:
        s = self.sup
        self.states.append((s.plants.tick, s.fault, s.torque_nm, s.fine_cmd_m))

    def publish_event(self, event, tick: int) -> None:
        self.events.append((event, tick))

    def log_info(self, text: str) -> None:
        self.infos.append(text)

    def log_error(self, text: str) -> None:
        self.errors.append(text)

    def run_ended(self) -> None:
        self.ended += 1

    @property
    def ticks(self) -> list[int]:
        return [t for t, *_ in self.states]


@pytest.fixture(scope='module')
def plant():
    return Scenario.from_yaml(DEFAULT).plant


@pytest.fixture(scope='module')
def base_cfg():
    return Scenario.from_yaml(DEFAULT).sim


def make(plant, base_cfg, start=True, **changes):
    out = Recorder()
    sup = SimSupervisor(plant, replace(base_cfg, **changes), START_M, out)
    out.sup = sup
    if start:
        assert sup.try_start([], 0.0)
        assert sup.started and out.ticks == [0]
    return sup, out


def answer(sup, now_s, coarse=True, fine=True, governor=True, torque=(0.0, 0.0),
           u=(0.0, 0.0)):
    """Send what the controllers send for the current tick (the governor one period ahead)."""
    i = sup.plants.tick
    k, j = divmod(i, sup.nf)
    if j == 0:
        if governor:
            sup.on_coarse_ref(k + 1)
        if coarse:
            sup.on_coarse_cmd(k, torque, now_s)
    if fine:
        sup.on_fine_cmd(i, u, now_s)


# -- start gate ------------------------------------------------------------------------------
def test_start_gate_names_every_required_node():
    required = ('governor', 'mpc', 'fine', 'recorder')
    everyone = ['/governor', '/mpc', '/fine', '/recorder']
    assert missing_start_nodes(required, everyone, 4) == []
    # an extra subscriber (a plotting tool) never stands in for the recorder
    plotter = ['/governor', '/mpc', '/fine', '/plotjuggler']
    assert missing_start_nodes(required, plotter, 4) == ['recorder']
    assert missing_start_nodes(required, plotter + ['/recorder'], 5) == []
    # discovered but not yet matched with the publisher: not ready
    assert missing_start_nodes(required, everyone, 3) == list(required)
    # a name with a namespace is compared with the fully qualified name
    assert missing_start_nodes(['/a/fine'], ['/b/fine'], 1) == ['/a/fine']
    assert missing_start_nodes(['/a/fine'], ['/a/fine'], 1) == []
    assert missing_start_nodes([], [], 0) == []


def test_start_nodes_parameter(base_cfg):
    from dualstage_common.params import ParamError
    cfg = replace(base_cfg, start_nodes='governor, mpc,fine ,recorder', start_subscribers=4)
    assert cfg.start_node_names == ('governor', 'mpc', 'fine', 'recorder')
    assert replace(cfg, start_subscribers=3).start_node_names == ('governor', 'mpc', 'fine')
    assert replace(cfg, start_subscribers=0).start_node_names == ()
    with pytest.raises(ParamError, match='more than the 4 names'):
        replace(cfg, start_subscribers=5)
    for bad in ('governor,,fine', 'gov ernor', ','):
        with pytest.raises(ParamError, match='start_nodes'):
            replace(cfg, start_nodes=bad, start_subscribers=1)


def test_start_waits_then_ends_unstarted_after_the_timeout(plant, base_cfg):
    sup, out = make(plant, base_cfg, start=False, start_timeout_s=0.3)
    assert not sup.try_start(['recorder'], 5.0)            # first look
    assert not sup.try_start(['recorder'], 5.3)            # not yet past the timeout
    assert not sup.done and out.states == []
    assert sup.try_start(['mpc', 'recorder'], 5.31)
    assert sup.done and not sup.started and sup.run_end == RunEnd.NOT_STARTED
    assert sup.exit_status == 6 and sup.plants.tick == 0 and out.states == []
    assert sup.status.startswith('aborted: mpc, recorder not subscribed')
    assert out.ended == 1 and 'run aborted' in out.errors[0]
    assert sup.try_start([], 6.0) and not sup.started     # decided: it stays unstarted


def test_start_publishes_tick_zero(plant, base_cfg):
    sup, out = make(plant, base_cfg, start=False)
    assert not sup.try_start(['fine'], 1.0)
    assert sup.try_start([], 1.5)
    assert sup.started and out.ticks == [0] and sup.start_s == 1.5
    assert sup.plants.coarse_pos_m.tolist() == list(START_M)


# -- lockstep gate ---------------------------------------------------------------------------
def test_lockstep_tick_waits_for_fine_and_coarse_command(plant, base_cfg):
    sup, out = make(plant, base_cfg)
    sup.on_fine_cmd(0, (1e-4, 0.0), 0.1)
    assert sup.plants.tick == 0                        # coarse_cmd(0) missing
    sup.on_coarse_cmd(0, (0.1, -0.1), 0.1)
    assert sup.plants.tick == 1 and out.ticks == [0, 1]
    assert out.states[-1][2:] == ((0.1, -0.1), (1e-4, 0.0))
    sup.on_fine_cmd(1, (2e-4, 0.0), 0.2)               # within the period: fine only
    assert sup.plants.tick == 2 and sup.torque_nm == (0.1, -0.1)   # torque held (ZOH)


def test_lockstep_period_start_waits_for_the_governor(plant, base_cfg):
    sup, out = make(plant, base_cfg)
    t = 0.0
    while sup.plants.tick < sup.nf:
        answer(sup, t, governor=False)
        t += 1e-3
    assert sup.plants.tick == sup.nf                   # tick 25 = period 1 start
    sup.on_coarse_cmd(1, (0.0, 0.0), t)
    sup.on_fine_cmd(sup.nf, (0.0, 0.0), t)
    assert sup.plants.tick == sup.nf                   # coarse_ref(1) not out yet
    sup.on_coarse_ref(1)
    sup.on_fine_cmd(sup.nf, (0.0, 0.0), t)             # a duplicate: ignored ...
    assert sup.ignored == 1 and sup.plants.tick == sup.nf
    sup.on_coarse_ref(2)
    sup.try_advance(t)                                 # ... the stored commands now go
    assert sup.plants.tick == sup.nf + 1


def test_duplicate_and_stale_commands_are_ignored_and_counted(plant, base_cfg):
    sup, out = make(plant, base_cfg)
    answer(sup, 0.0)
    assert sup.plants.tick == 1
    sup.on_coarse_cmd(0, (0.4, 0.4), 0.0)              # stale: tick 0 was taken
    sup.on_fine_cmd(0, (1.0, 1.0), 0.0)                # stale
    sup.on_fine_cmd(3, (1e-4, 0.0), 0.0)               # ahead: stored
    sup.on_fine_cmd(3, (2e-4, 0.0), 0.0)               # duplicate of a stored one
    assert sup.ignored == 3 and sup.plants.tick == 1
    sup.on_fine_cmd(1, (0.0, 0.0), 0.0)
    sup.on_fine_cmd(2, (0.0, 0.0), 0.0)
    assert sup.plants.tick == 4 and out.states[-1][3] == (1e-4, 0.0)   # the first copy won
    assert sup.torque_nm == (0.0, 0.0)


def test_lockstep_resends_the_awaited_state(plant, base_cfg):
    sup, out = make(plant, base_cfg, resend_after_s=0.2, lockstep_timeout_s=2.0)
    sup.check_lockstep_timeout(0.19)
    assert sup.resent == 0 and out.ticks == [0]
    sup.check_lockstep_timeout(0.2)
    assert sup.resent == 1 and out.ticks == [0, 0]
    sup.check_lockstep_timeout(0.3)                    # not another resend_after_s yet
    assert sup.resent == 1
    sup.check_lockstep_timeout(0.41)
    assert sup.resent == 2 and out.ticks == [0, 0, 0]
    answer(sup, 0.5)                                   # progress: the wait starts again
    sup.check_lockstep_timeout(0.6)
    assert sup.resent == 2 and sup.fault == Fault.NONE
    assert sup.poll(0.6) == LOCKSTEP_POLL_S            # unpaced: the node only waits


def run_lockstep_until(sup, tick, t=0.0, **kw):
    while sup.plants.tick < tick and not sup.done:
        answer(sup, t, **kw)
        t += 1e-3
    return t


def test_lockstep_mpc_silent_brakes_coarse_and_holds_fine(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5)
    t = run_lockstep_until(sup, sup.nf, torque=(0.5, -0.5), u=(3e-4, -2e-4))
    moving = abs(sup.plants.coarse[0].vel_mps)
    assert moving > 1e-4
    sup.on_coarse_ref(1)
    sup.on_coarse_ref(2)
    sup.on_fine_cmd(sup.nf, (3e-4, -2e-4), t)          # the fine node answered; no torque
    sup.check_lockstep_timeout(t + 0.49)
    assert sup.fault == Fault.NONE
    sup.check_lockstep_timeout(t + 0.5)
    assert sup.fault == Fault.COARSE_CMD and sup.fine_action == FineAction.HOLD
    assert sup.fault_tick == sup.nf and sup.paced and 'mpc silent' in sup.fault_cause
    assert 'no coarse_cmd for step 1' in out.errors[0]
    run_paced(sup, t + 0.5)
    assert sup.done and sup.run_end == RunEnd.SAFE_STOP and sup.exit_status == 5
    after = [s for s in out.states if s[0] > sup.fault_tick]
    assert after and all(f == Fault.COARSE_CMD for _, f, _, _ in after)
    assert {cmd for *_, cmd in after} == {(3e-4, -2e-4)}          # fine held
    assert all(abs(c.vel_mps) <= 1e-6 for c in sup.plants.coarse)
    assert 'both stages at rest' in sup.status
    (event, tick), = out.events
    assert event.kind == EventKind.ABORTED and tick == sup.plants.tick
    assert event.cause == sup.status and out.ended == 1


def run_paced(sup, t, limit_s=5.0):
    """Call poll as a spinning node would, on a clock that moves to each due time."""
    end = t + limit_s
    while not sup.done and t < end:
        wait = sup.poll(t)
        if wait is not None:
            t += wait
    return t


def test_lockstep_fine_silent_goes_neutral(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5)
    t = run_lockstep_until(sup, 40, u=(2e-3, -1e-3))
    answer(sup, t, fine=False)
    sup.check_lockstep_timeout(t + 0.5)
    assert sup.fault == Fault.FINE_CMD and sup.fine_action == FineAction.NEUTRAL
    assert sup.fault_tick == 40 and 'fine silent' in sup.fault_cause
    run_paced(sup, t + 0.5)
    assert sup.run_end == RunEnd.SAFE_STOP
    assert out.states[-1][3] == (0.0, 0.0)                        # ramped to 0
    # not before the ramp of the larger command (2 mm) reached 0
    ramp = NeutralRamp(plant.fine[0], sup.tf_s, 2e-3)
    ramp_ticks = 0
    while not ramp.done:
        ramp.next_m()
        ramp_ticks += 1
    assert sup.plants.tick - sup.fault_tick >= ramp_ticks > 10
    assert all(r.done for r in sup.ramps)
    assert all(abs(f.pos_m) <= 1e-6 for f in sup.plants.fine)


def test_lockstep_governor_silent_keeps_the_fine_node_tracking(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5)
    t = run_lockstep_until(sup, sup.nf, governor=False)
    # at the period start: mpc and fine answered, the governor's coarse_ref(1) never came
    sup.on_coarse_cmd(1, (0.0, 0.0), t)
    sup.on_fine_cmd(sup.nf, (0.0, 0.0), t)
    sup.check_lockstep_timeout(t + 0.5)
    assert sup.fault == Fault.GOVERNOR and sup.fine_action == FineAction.TRACK
    assert not sup.paced and 'governor silent' in sup.fault_cause
    # the stored fine command of that tick was taken at once (still lockstep: fine alive)
    assert sup.plants.tick == sup.nf + 1
    # at rest from the start, so one safe-stop tick ends it
    assert sup.done and sup.run_end == RunEnd.SAFE_STOP


def test_a_second_fault_while_tracking_sends_the_fine_stage_neutral(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5, safe_stop_time_s=1.0)
    t = run_lockstep_until(sup, sup.nf, governor=False, u=(1e-3, 1e-3))
    sup.on_coarse_cmd(1, (0.0, 0.0), t)
    sup.on_fine_cmd(sup.nf, (1e-3, 1e-3), t)
    sup.check_lockstep_timeout(t + 0.5)
    assert sup.fault == Fault.GOVERNOR and not sup.done     # fine stage still moving
    sup.check_lockstep_timeout(t + 1.01)                    # the fine node is silent too
    assert sup.fine_action == FineAction.NEUTRAL and sup.fault == Fault.GOVERNOR
    assert 'then no fine_cmd' in sup.fault_cause and sup.paced
    run_paced(sup, t + 1.0)
    assert sup.run_end == RunEnd.SAFE_STOP and 'fine neutral' in sup.status


def test_safe_stop_ends_after_safe_stop_time_when_not_at_rest(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5, safe_stop_time_s=0.01)
    t = run_lockstep_until(sup, sup.nf, governor=False)
    sup.on_coarse_cmd(1, (0.0, 0.0), t)
    sup.on_fine_cmd(sup.nf, (1e-3, 0.0), t)
    sup.check_lockstep_timeout(t + 0.5)
    assert sup.fault == Fault.GOVERNOR
    # the fine node keeps tracking a moving command: the fine stage never rests
    i = 0
    while not sup.done:
        i += 1
        sup.on_fine_cmd(sup.plants.tick, ((-1) ** i * 1e-3, 0.0), t + 0.5)
    assert sup.plants.tick - sup.fault_tick == 10          # 0.01 s at Tf = 1 ms
    assert 'not at rest after sim.safe_stop_time_s = 0.01 s' in sup.status
    assert sup.run_end == RunEnd.SAFE_STOP and out.ended == 1


# -- how a run ends --------------------------------------------------------------------------
def test_finished_ends_after_the_settle_time(plant, base_cfg):
    sup, out = make(plant, base_cfg, settle_time_s=0.05)
    sup.on_event(int(EventKind.FINISHED), 1)
    assert sup.status == 'finished' and not sup.done
    sup.on_event(int(EventKind.STALLED), 1)                # the first ending counts
    assert sup.status == 'finished'
    run_lockstep_until(sup, 10 * sup.nf)
    # FINISHED at step 1, 2 settle steps, and the step's own period: tick (1 + 2 + 1) Nf
    assert sup.done and sup.plants.tick == 4 * sup.nf
    assert sup.run_end == RunEnd.FINISHED and sup.exit_status == 0 and out.ended == 1
    assert out.infos[-1].startswith(f'run finished at tick {4 * sup.nf}')


def test_stalled_and_timeout_endings(plant, base_cfg):
    sup, _ = make(plant, base_cfg)
    sup.on_event(int(EventKind.STALLED), 2)
    run_lockstep_until(sup, 10 * sup.nf)
    assert sup.plants.tick == 3 * sup.nf and sup.run_end == RunEnd.STALLED
    assert sup.exit_status == 3
    sup, _ = make(plant, base_cfg, max_run_time_s=0.05)    # 2 coarse steps
    run_lockstep_until(sup, 10 * sup.nf)
    assert sup.plants.tick == 2 * sup.nf and sup.status == 'timeout'
    assert sup.run_end == RunEnd.TIMEOUT and sup.exit_status == 4


# -- realtime --------------------------------------------------------------------------------
def realtime(plant, base_cfg, **changes):
    return make(plant, base_cfg, mode='realtime', **changes)


def test_realtime_first_tick_waits_for_the_commands_of_state_zero(plant, base_cfg):
    sup, out = realtime(plant, base_cfg, lockstep_timeout_s=1.0)
    assert sup.paced
    assert sup.poll(0.1) == START_POLL_S
    sup.on_fine_cmd(0, (0.0, 0.0), 0.1)
    assert sup.poll(0.2) == START_POLL_S                 # coarse_cmd(0) still missing
    sup.on_coarse_cmd(0, (0.2, 0.0), 0.2)
    tf = sup.tf_s
    assert sup.poll(0.3) == pytest.approx(tf)            # the schedule starts now
    assert sup.poll(0.3 + tf) is None and sup.plants.tick == 1
    assert out.states[-1][2] == (0.2, 0.0) and sup.misses_fine == 0


def test_realtime_start_gives_up_waiting_after_the_lockstep_timeout(plant, base_cfg):
    sup, out = realtime(plant, base_cfg, lockstep_timeout_s=1.0)
    assert sup.poll(0.99) == START_POLL_S
    assert sup.poll(1.0) == pytest.approx(sup.tf_s)
    sup.poll(1.0 + sup.tf_s)
    # nothing came within lockstep_timeout_s of the start: fine silent
    assert sup.fault == Fault.FINE_CMD and 'of the start' in sup.fault_cause


def test_realtime_pacing_counts_overruns_and_keeps_a_gap(plant, base_cfg):
    sup, out = realtime(plant, base_cfg)
    tf = sup.tf_s
    sup.on_fine_cmd(0, (0.0, 0.0), 0.0)
    sup.on_coarse_cmd(0, (0.0, 0.0), 0.0)
    assert sup.poll(0.0) == pytest.approx(tf)
    assert sup.poll(tf) is None and sup.next_tick_s == pytest.approx(2 * tf)
    # the loop was away for 5 periods: one overrun, the schedule restarts from now
    late = 7 * tf
    sup.on_fine_cmd(1, (0.0, 0.0), late)
    assert sup.poll(late) is None and sup.overruns == 1
    assert sup.next_tick_s == pytest.approx(late + tf)
    # slightly late (within a period): caught up, but no sooner than MIN_TICK_GAP
    slightly = sup.next_tick_s + 0.9 * tf
    assert sup.poll(slightly) is None and sup.overruns == 1
    assert sup.next_tick_s == pytest.approx(slightly + MIN_TICK_GAP * tf)
    assert sup.misses_fine == 1 and list(sup.fine_miss_ticks) == [2]


def feed_realtime(sup, t, ticks, coarse=True, fine=True, governor=True):
    """Run `ticks` paced ticks, answering each state at once, with the streams chosen."""
    for _ in range(ticks):
        if sup.done or sup.fault != Fault.NONE:
            break
        answer(sup, t, coarse=coarse, fine=fine, governor=governor)
        wait = sup.poll(t)
        while wait is not None:
            t += wait
            wait = sup.poll(t)
    return t


@pytest.mark.parametrize('silent, fault, who', [
    ('coarse', Fault.COARSE_CMD, 'mpc silent'),
    ('fine', Fault.FINE_CMD, 'fine silent'),
    ('governor', Fault.GOVERNOR, 'governor silent')])
def test_realtime_watchdogs(plant, base_cfg, silent, fault, who):
    sup, out = realtime(plant, base_cfg, watchdog_s=0.1, governor_watchdog_s=0.2)
    t = feed_realtime(sup, 0.0, 60)
    assert sup.armed and sup.fault == Fault.NONE and sup.misses_fine == 0
    streams = {'coarse': True, 'fine': True, 'governor': True, silent: False}
    silent_from = sup.plants.tick
    feed_realtime(sup, t, 400, **streams)
    assert sup.fault == fault and who in sup.fault_cause
    limit_s = 0.2 if silent == 'governor' else 0.1
    # silence is counted in ticks run since the stream's last message (the answer to state
    # `last`: each tick for fine_cmd, each period start for coarse_cmd and coarse_ref); the
    # tick that finds it above limit_s / Tf ticks is the first one not taken
    last = silent_from - 1 if silent == 'fine' else (silent_from - 1) // sup.nf * sup.nf
    assert sup.fault_tick - last == round(limit_s / sup.tf_s)
    run_paced(sup, t + 1.0)
    assert sup.done and sup.run_end == RunEnd.SAFE_STOP


def test_realtime_missing_coarse_command_brakes_and_counts_a_miss(plant, base_cfg):
    sup, out = realtime(plant, base_cfg)
    t = feed_realtime(sup, 0.0, sup.nf)                     # period 0, then a torque ...
    sup.on_coarse_cmd(1, (0.5, 0.5), t)
    t = feed_realtime(sup, t, sup.nf, coarse=False)        # ... period 1 applies it
    assert sup.torque_nm == (0.5, 0.5) and sup.misses_coarse == 0
    t = feed_realtime(sup, t, 1, coarse=False)             # period 2 starts without cmd(1)?
    assert sup.misses_coarse == 0                          # cmd(1) was applied: no miss yet
    t = feed_realtime(sup, t, sup.nf, coarse=False)        # period 3: cmd(2) never came
    assert sup.misses_coarse == 1 and sup.coarse_stale
    brake = sup.brake_torques_nm()
    assert out.states[-1][2] != (0.5, 0.5) and abs(brake[0]) <= plant.coarse[0].u_max_nm
    sup.on_coarse_cmd(3, (0.0, 0.0), t)                     # a newer command ends braking
    feed_realtime(sup, t, 1, coarse=False)
    assert not sup.coarse_stale and sup.applied_k == 3


def test_realtime_ignores_stale_commands_by_what_was_applied(plant, base_cfg):
    sup, _ = realtime(plant, base_cfg)
    t = feed_realtime(sup, 0.0, 5)
    assert sup.applied_i == 4
    sup.on_fine_cmd(3, (1.0, 1.0), t)                     # older than the one applied
    sup.on_coarse_cmd(0, (1.0, 1.0), t)
    assert sup.ignored == 2
    assert len(sup.fine_round_trip_s) == 4                 # states 1..4 answered at once
    assert all(rt >= 0.0 for rt in sup.fine_round_trip_s)


def test_lockstep_start_waits_for_the_governor_then_counts_from_its_first_horizon(plant,
                                                                                  base_cfg):
    # the governor answers state 0 once its own subscribers are matched (start_gate): until
    # its first horizon the wait is part of the start (start_timeout_s, not the lockstep
    # timeout); the commands of tick 0 then get lockstep_timeout_s from when it came
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5, start_timeout_s=5.0)
    sup.check_lockstep_timeout(4.9)
    assert sup.fault == Fault.NONE and sup.resent >= 1
    sup.on_coarse_ref(0, 4.9)
    sup.on_coarse_ref(1, 4.9)
    sup.check_lockstep_timeout(5.3)
    assert sup.fault == Fault.NONE
    sup.check_lockstep_timeout(5.4)
    assert sup.fault == Fault.COARSE_CMD and 'no coarse_cmd for step 0' in sup.fault_cause


def test_lockstep_start_names_a_governor_that_never_answers(plant, base_cfg):
    sup, out = make(plant, base_cfg, lockstep_timeout_s=0.5, start_timeout_s=5.0)
    sup.check_lockstep_timeout(4.99)
    assert sup.fault == Fault.NONE
    sup.check_lockstep_timeout(5.0)
    assert sup.fault == Fault.GOVERNOR
    assert 'no coarse_ref for step 0 within 5.0 s (governor silent)' in sup.fault_cause
