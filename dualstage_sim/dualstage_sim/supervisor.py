"""
The sim's run supervisor (ROS-free): start gate, lockstep gate, realtime pacing, watchdogs,
safe stop and how the run ended.

It owns the plants (dualstage_sim.plants) and decides, from the commands it is handed and the
time it is told (every `now_s` argument is a steady wall-clock reading [s]; nothing in here
reads a clock), when a tick advances, which inputs the plants hold over it, when a stream is
silent and what the safety layer (dualstage_sim.safe_stop) then does. The sim node
(dualstage_sim.sim_node) is its adapter: parameters, subscriptions, the state, /clock and
event messages, and the spin loop that calls `poll` and `check_lockstep_timeout`.

Lockstep: state(i) is published and the tick advances once fine_cmd(i) and, at a coarse
step k >= 1, coarse_cmd(k) and the governor's coarse_ref(k) (its liveness) are there; the
awaited state is published again every sim.resend_after_s; after sim.lockstep_timeout_s the
missing stream is declared silent. Realtime: `poll` runs a tick every Tf on the steady clock
with the latest commands (zero-order hold) and counts deadline misses; a stream silent for
sim.watchdog_s (sim.governor_watchdog_s) worth of ticks is declared silent. A silent stream
starts a safe stop that ends once both stages rest or after sim.safe_stop_time_s.
"""

from __future__ import annotations

from array import array
from typing import Protocol, Sequence

from dualstage_common.horizon import EventKind, GovernorEvent
from dualstage_common.plant_config import PlantConfig
from dualstage_common.run_outcome import RunEnd
from dualstage_sim.config import SimConfig
from dualstage_sim.plants import DualStagePlant
from dualstage_sim.safe_stop import AT_REST_M, AT_REST_MPS, CoarseBrake, Fault, fine_action_for
from dualstage_sim.safe_stop import FineAction, NeutralRamp

# Realtime: least wall time between two ticks, in periods Tf, when catching up a late tick.
MIN_TICK_GAP = 0.75
LOCKSTEP_POLL_S = 0.05       # unpaced: longest wait for a callback between two timeout checks
START_POLL_S = 0.01          # realtime start: wait between two looks for the first commands
STREAMS = ('coarse_cmd', 'fine_cmd', 'coarse_ref')


class SupervisorOutput(Protocol):
    """What the supervisor asks its adapter to do (the sim node publishes and logs)."""

    def publish_state(self) -> None:
        """Publish the state of the current tick (the supervisor's plants and inputs)."""

    def publish_event(self, event: GovernorEvent, tick: int) -> None:
        """Publish an event stamped with the sim time of tick."""

    def log_info(self, text: str) -> None:
        """Log a line at info level."""

    def log_error(self, text: str) -> None:
        """Log a line at error level."""

    def run_ended(self) -> None:
        """Be told, once, that the run is over (status and run_end are final)."""


class SimSupervisor:
    """
    The plants, their inputs, and every decision of the sim's run, with time passed in.

    Attributes read by the adapter and the tests: plants, torque_nm and fine_cmd_m (the inputs
    held over the tick just taken), misses_fine/misses_coarse (realtime deadline misses),
    ignored (duplicate or stale commands), resent (lockstep re-sends), overruns (realtime
    ticks more than one period late), fault, fault_cause, fault_tick, fine_action, started,
    done, status (text) and run_end (RunEnd); the realtime timing record tick_times_s,
    fine_round_trip_s, fine_miss_ticks.
    """

    def __init__(self, plant: PlantConfig, cfg: SimConfig, start_m: Sequence[float],
                 out: SupervisorOutput) -> None:
        self.plant_cfg = plant
        self.cfg = cfg
        self.out = out
        timing = plant.timing
        self.nf = timing.nf
        self.tf_s = timing.tf_s
        self.plants = DualStagePlant(plant, cfg.substeps)
        self.plants.reset(start_m)
        self.torque_nm: tuple[float, float] = (0.0, 0.0)
        self.fine_cmd_m: tuple[float, float] = (0.0, 0.0)
        self.fine_cmds: dict[int, tuple[float, float]] = {}
        self.coarse_cmds: dict[int, tuple[float, float]] = {}
        self.misses_fine = 0
        self.misses_coarse = 0
        self.applied_k = -1
        self.applied_i = -1
        self.ignored = 0
        self.resent = 0
        self.overruns = 0
        self.last_ref_step = -1
        self.ticks_silent = dict.fromkeys(STREAMS, 0)
        self.armed = False          # realtime watchdogs count from the first fine command
        self.fine_heard = False
        self.coarse_stale = False   # realtime: a coarse period passed without its command
        self.fault = Fault.NONE
        self.fault_cause = ''
        self.fault_tick = -1
        self.fine_action = FineAction.TRACK
        self.brakes = tuple(CoarseBrake(c, timing.tf_s) for c in plant.coarse)
        self.ramps: tuple[NeutralRamp, ...] = ()
        self.started = False
        self.done = False
        self.end_tick: int | None = None
        self.status = 'running'
        self.run_end: RunEnd | None = None
        self.waiting_since_s: float | None = None     # the start gate's first look
        self.start_s = 0.0
        self.last_advance_s = 0.0
        self.last_resend_s = 0.0
        self.next_tick_s: float | None = None         # paced: when the next tick is due
        self.tick_times_s = array('d')
        self.fine_round_trip_s = array('d')
        self.fine_miss_ticks = array('q')

    # -- start and end -----------------------------------------------------------------------
    def try_start(self, missing: Sequence[str], now_s: float) -> bool:
        """
        Start the run (publish tick 0) once nothing is missing; say if the start is decided.

        missing: the nodes the start gate still waits for (missing_start_nodes). If some are
        still missing sim.start_timeout_s after the first look, the run ends unstarted
        (RunEnd.NOT_STARTED) naming them: nothing has moved.
        """
        if self.started or self.done:
            return True
        if missing:
            if self.waiting_since_s is None:
                self.waiting_since_s = now_s
            elif now_s - self.waiting_since_s > self.cfg.start_timeout_s:
                self.status = (f'aborted: {", ".join(missing)} not subscribed to the state '
                               f'after sim.start_timeout_s = {self.cfg.start_timeout_s} s; '
                               'nothing moved')
                self.run_end = RunEnd.NOT_STARTED
                self.done = True
                self.out.log_error(f'run {self.status} at tick 0')
                self.out.run_ended()
                return True
            return False
        self.started = True
        self.last_advance_s = self.last_resend_s = self.start_s = now_s
        self.out.log_info(f'starting in {self.cfg.mode} mode')
        self.out.publish_state()
        return True

    def on_event(self, kind: int, step: int) -> None:
        """End the run sim.settle_time_s after FINISHED, after the current step on STALLED."""
        if self.end_tick is not None or self.fault != Fault.NONE:
            return
        if kind == EventKind.FINISHED:
            settle = self.cfg.settle_steps(self.plant_cfg.timing.ts_s)
            self.end_tick = (int(step) + settle + 1) * self.nf
            self.status, self.run_end = 'finished', RunEnd.FINISHED
        elif kind == EventKind.STALLED:
            self.end_tick = (int(step) + 1) * self.nf
            self.status, self.run_end = 'stalled', RunEnd.STALLED

    def check_end(self) -> bool:
        """Return True (and end the run, once) when the end tick or the time limit is reached."""
        limit = self.cfg.max_steps(self.plant_cfg.timing.ts_s) * self.nf
        if self.end_tick is None and self.plants.tick >= limit:
            self.end_tick, self.status = self.plants.tick, 'timeout'
            self.run_end = RunEnd.TIMEOUT
        if self.end_tick is not None and self.plants.tick >= self.end_tick:
            if not self.done:
                self.done = True
                self.out.log_info(
                    f'run {self.status} at tick {self.plants.tick}; deadline misses fine '
                    f'{self.misses_fine}, coarse {self.misses_coarse}; overruns '
                    f'{self.overruns}; ignored {self.ignored}; resent {self.resent}')
                self.out.run_ended()
            return True
        return False

    @property
    def exit_status(self) -> int:
        """Return the process exit status of the run (RunEnd; TIMEOUT if it never ended)."""
        return int(self.run_end if self.run_end is not None else RunEnd.TIMEOUT)

    # -- commands ----------------------------------------------------------------------------
    def on_coarse_cmd(self, k: int, torque_nm: tuple[float, float], now_s: float) -> None:
        """Store the torque of coarse step k; duplicate or stale steps are ignored."""
        self.ticks_silent['coarse_cmd'] = 0
        stale = k <= self.applied_k if self.cfg.mode == 'realtime' \
            else k * self.nf < self.plants.tick
        if stale or k in self.coarse_cmds:
            self.ignored += 1
            return
        self.coarse_cmds[k] = torque_nm
        self.try_advance(now_s)

    def on_fine_cmd(self, i: int, u_m: tuple[float, float], now_s: float) -> None:
        """Store the fine input of tick i; duplicate or stale ticks are ignored."""
        self.ticks_silent['fine_cmd'] = 0
        self.fine_heard = True
        stale = i <= self.applied_i if self.cfg.mode == 'realtime' else i < self.plants.tick
        if stale or i in self.fine_cmds:
            self.ignored += 1
            return
        self.fine_cmds[i] = u_m
        if 0 < i <= len(self.tick_times_s):  # state i came from the tick taken at [i - 1]
            self.fine_round_trip_s.append(now_s - self.tick_times_s[i - 1])
        self.try_advance(now_s)

    def on_coarse_ref(self, k: int, now_s: float | None = None) -> None:
        """
        Note the governor's progress: the newest coarse step it published.

        Lockstep: the first horizon (step 0) ends the governor's start; the wait for the
        commands of tick 0 (sim.lockstep_timeout_s) counts from now_s, when it came.
        """
        self.ticks_silent['coarse_ref'] = 0
        if self.last_ref_step < 0 <= int(k) and self.started and self.plants.tick == 0 \
                and now_s is not None:
            self.last_advance_s = max(self.last_advance_s, now_s)
        self.last_ref_step = max(self.last_ref_step, int(k))

    # -- lockstep ----------------------------------------------------------------------------
    @property
    def paced(self) -> bool:
        """Return True if ticks follow the wall clock (realtime, or a safe stop without fine)."""
        return self.cfg.mode == 'realtime' or (
            self.fault != Fault.NONE and self.fine_action != FineAction.TRACK)

    def try_advance(self, now_s: float) -> None:
        """Lockstep: advance while the commands of the current tick are there."""
        if self.cfg.mode != 'lockstep' or not self.started or self.paced:
            return
        while not self.done:
            i = self.plants.tick
            k, j = divmod(i, self.nf)
            if j == 0 and k >= 1 and self.fault == Fault.NONE and self.last_ref_step < k:
                return      # the governor's step k is not out yet (it is one period ahead)
            if i not in self.fine_cmds:
                return
            if self.fault != Fault.NONE:
                self.fine_cmd_m = self.fine_cmds.pop(i)
                self.advance_safe_stop(now_s)
                continue
            if j == 0:
                if k not in self.coarse_cmds:
                    return
                self.torque_nm = self.coarse_cmds.pop(k)
            self.fine_cmd_m = self.fine_cmds.pop(i)
            self.plants.advance(self.torque_nm, self.fine_cmd_m)
            self.last_advance_s = now_s
            self.out.publish_state()
            if self.check_end():
                return

    def check_lockstep_timeout(self, now_s: float) -> None:
        """
        Lockstep: re-publish the awaited state, or stop safely once an input is overdue.

        Simulated time stands still while the sim waits. Every sim.resend_after_s the state
        of the tick is published again (a lost state is re-delivered; the nodes answer a
        duplicate with their command again). After sim.lockstep_timeout_s the missing stream
        is declared silent: at a period start the governor's coarse_ref, then the coarse
        command (the fine node waits for it there), else the fine command.
        """
        if not self.started or self.done or self.cfg.mode != 'lockstep' or self.paced:
            return
        waited_s = now_s - self.last_advance_s
        i = self.plants.tick
        timeout_s = self.cfg.lockstep_timeout_s
        if i == 0 and self.last_ref_step < 0 and self.fault == Fault.NONE:
            # the governor answers state 0 once its own subscribers are matched
            # (dualstage_common.start_gate): part of the start, so it gets start_timeout_s
            timeout_s = max(timeout_s, self.cfg.start_timeout_s)
            if waited_s >= timeout_s:
                self.enter_safe_stop(Fault.GOVERNOR, f'no coarse_ref for step 0 within '
                                     f'{timeout_s} s (governor silent)', now_s)
                self.try_advance(now_s)
                return
        elif waited_s >= timeout_s:
            k, j = divmod(i, self.nf)
            if j == 0 and k >= 1 and self.last_ref_step < k and self.fault == Fault.NONE:
                self.enter_safe_stop(Fault.GOVERNOR, f'no coarse_ref for step {k} within '
                                     f'{timeout_s} s (governor silent)', now_s)
                self.try_advance(now_s)
            elif j == 0 and k not in self.coarse_cmds and self.fault == Fault.NONE:
                self.enter_safe_stop(Fault.COARSE_CMD, f'no coarse_cmd for step {k} within '
                                     f'{timeout_s} s (mpc silent)', now_s)
            elif i not in self.fine_cmds:
                self.enter_safe_stop(Fault.FINE_CMD, f'no fine_cmd for tick {i} within '
                                     f'{timeout_s} s (fine silent)', now_s)
            return
        if now_s - self.last_resend_s >= self.cfg.resend_after_s and \
                waited_s >= self.cfg.resend_after_s:
            self.last_resend_s = now_s
            self.resent += 1
            self.out.publish_state()

    # -- realtime ----------------------------------------------------------------------------
    def poll(self, now_s: float) -> float | None:
        """
        Take the tick that is due at now_s, if any; return how long the adapter may wait.

        The return value is the longest time [s] the adapter may serve callbacks before it
        calls again (None: call again at once). Unpaced (lockstep, or not started) it only
        waits LOCKSTEP_POLL_S; the adapter calls check_lockstep_timeout after each wait.
        Paced ticks (realtime, and safe-stop ticks that need no command) run here, on the
        caller's loop rather than an rclpy timer: an overdue timer is served before
        subscriptions, so a loop that falls behind would starve the commands it waits for.
        A tick that starts more than one period late is counted as an overrun and the
        schedule restarts from now. The first realtime tick waits until the commands of
        state 0 are there (at most sim.lockstep_timeout_s): the run starts with the loop
        closed, not with the controllers' first-call warm-up. A late tick is caught up, but
        the next one comes no sooner than MIN_TICK_GAP periods after it, so that the fine
        node keeps most of its period.
        """
        if self.done:
            return None
        if not self.paced or not self.started:
            return LOCKSTEP_POLL_S
        tf_s = self.tf_s
        if self.next_tick_s is None:
            if self.cfg.mode == 'realtime' and self.plants.tick == 0 and \
                    not self._first_commands_in(now_s):
                return START_POLL_S
            self.next_tick_s = now_s + tf_s
        if now_s < self.next_tick_s:
            return self.next_tick_s - now_s
        self.on_tick(now_s)
        next_s = self.next_tick_s + tf_s
        if now_s - next_s > tf_s:
            self.overruns += 1
            next_s = now_s + tf_s
        self.next_tick_s = max(next_s, now_s + MIN_TICK_GAP * tf_s)
        return None

    def _first_commands_in(self, now_s: float) -> bool:
        """Realtime start: True once fine and coarse commands of state 0 are there (or late)."""
        return (0 in self.fine_cmds and 0 in self.coarse_cmds) or \
            now_s - self.last_advance_s >= self.cfg.lockstep_timeout_s

    def on_tick(self, now_s: float) -> None:
        """
        Paced tick: apply the latest commands (zero-order hold), count misses, advance.

        The fine command of state i is due at the next tick (one Tf); the coarse command of
        step k by the end of its period (Ts). A late command still replaces an older one when
        it arrives (it is the latest); the tick it missed is counted. A coarse period that
        ends without its command is followed by braking (dualstage_sim.safe_stop.CoarseBrake)
        until a newer command comes: a torque is never held for more than two periods.
        """
        if self.done:
            return
        self.tick_times_s.append(now_s)
        if self.fault != Fault.NONE:
            self.advance_safe_stop(now_s)
            return
        if self.check_watchdog(now_s):
            return
        i = self.plants.tick
        k, j = divmod(i, self.nf)
        if self.coarse_cmds:
            newest = max(self.coarse_cmds)
            self.torque_nm = self.coarse_cmds[newest]
            self.applied_k = newest
            self.coarse_cmds.clear()
            self.coarse_stale = False
        if j == 0 and k > 0 and self.applied_k < k - 1:
            # the torque of step k-1 never came: the one held is two periods old; brake
            # until a newer command comes (a stale torque is held for at most one period)
            self.misses_coarse += 1
            self.coarse_stale = True
        if self.coarse_stale:
            self.torque_nm = self.brake_torques_nm()
        if i not in self.fine_cmds:
            self.misses_fine += 1
            self.fine_miss_ticks.append(i)
        if self.fine_cmds:
            newest = max(self.fine_cmds)
            self.fine_cmd_m = self.fine_cmds[newest]
            self.applied_i = newest
            self.fine_cmds.clear()
        self.plants.advance(self.torque_nm, self.fine_cmd_m)
        self.out.publish_state()
        self.check_end()

    def check_watchdog(self, now_s: float) -> bool:
        """
        Realtime: start a safe stop if a stream was silent for sim.watchdog_s; say if so.

        Silence is counted in ticks run since the stream's last message, not in wall time,
        so that a sim that was itself descheduled does not blame the others.
        """
        if not self.armed:
            # the loop is closed once the first fine command came (it needs the governor's
            # refs); before that only the start itself is watched
            if self.fine_heard:
                self.armed = True
                self.ticks_silent = dict.fromkeys(self.ticks_silent, 0)
            elif now_s - self.start_s > self.cfg.lockstep_timeout_s:
                self.enter_safe_stop(Fault.FINE_CMD, 'no fine_cmd within sim.lockstep_timeout_s '
                                     f'= {self.cfg.lockstep_timeout_s} s of the start', now_s)
                return True
            else:
                return False
        for stream, fault, who, limit_s, key in (
                ('coarse_cmd', Fault.COARSE_CMD, 'mpc', self.cfg.watchdog_s, 'watchdog_s'),
                ('fine_cmd', Fault.FINE_CMD, 'fine', self.cfg.watchdog_s, 'watchdog_s'),
                ('coarse_ref', Fault.GOVERNOR, 'governor', self.cfg.governor_watchdog_s,
                 'governor_watchdog_s')):
            self.ticks_silent[stream] += 1
            if self.ticks_silent[stream] > limit_s / self.tf_s:
                self.enter_safe_stop(fault, f'no {stream} for {self.ticks_silent[stream]} ticks '
                                     f'(> sim.{key} = {limit_s} s; {who} silent)', now_s)
                return True
        return False

    # -- safe stop ---------------------------------------------------------------------------
    def enter_safe_stop(self, fault: Fault, cause: str, now_s: float) -> None:
        """
        Take over the plants (dualstage_sim.safe_stop) for the fault, or escalate.

        A second fault during a safe stop only matters if the fine stage was still tracking
        (the governor was silent and then the fine node too): the fine stage goes neutral.
        """
        if self.fault != Fault.NONE:
            if fault == Fault.FINE_CMD and self.fine_action == FineAction.TRACK:
                self.fault_cause += f'; then {cause}'
                self._start_fine_action(FineAction.NEUTRAL)
            return
        self.fault, self.fault_cause, self.fault_tick = fault, cause, self.plants.tick
        self.last_advance_s = now_s    # the watchdog starts again
        self._start_fine_action(fine_action_for(fault))
        self.coarse_cmds.clear()
        self.out.log_error(
            f'fault at t = {self.plants.time_s:.3f} s (tick {self.plants.tick}): {cause}; '
            f'safe stop: coarse braking, fine {self.fine_action.value}')

    def _start_fine_action(self, action: FineAction) -> None:
        self.fine_action = action
        if action == FineAction.NEUTRAL:
            self.ramps = tuple(NeutralRamp(f, self.tf_s, u)
                               for f, u in zip(self.plant_cfg.fine, self.fine_cmd_m))

    def brake_torques_nm(self) -> tuple[float, float]:
        """Return the braking torques (x, y) [N m] for the coarse state now (CoarseBrake)."""
        return tuple(b.torque_nm(c.pos_m, c.vel_mps)
                     for b, c in zip(self.brakes, self.plants.coarse))

    def advance_safe_stop(self, now_s: float) -> None:
        """Advance one tick under the safe-stop inputs; end the run once both stages rest."""
        p = self.plants
        self.torque_nm = self.brake_torques_nm()
        if self.fine_action == FineAction.NEUTRAL:
            self.fine_cmd_m = tuple(r.next_m() for r in self.ramps)
        elif self.fine_action == FineAction.TRACK and self.cfg.mode == 'realtime' and \
                self.fine_cmds:
            self.fine_cmd_m = self.fine_cmds[max(self.fine_cmds)]
        self.fine_cmds.clear()
        self.coarse_cmds.clear()
        p.advance(self.torque_nm, self.fine_cmd_m)
        self.last_advance_s = now_s
        self.out.publish_state()
        resting = all(abs(c.vel_mps) <= AT_REST_MPS for c in p.coarse) and all(
            abs(f.vel_mps) <= AT_REST_MPS and abs(f.pos_m - u) <= AT_REST_M
            for f, u in zip(p.fine, self.fine_cmd_m)) and all(r.done for r in self.ramps)
        elapsed_s = (p.tick - self.fault_tick) * p.tf_s
        if resting or elapsed_s >= self.cfg.safe_stop_time_s:
            how = (f'both stages at rest after {elapsed_s:.3f} s' if resting else
                   f'not at rest after sim.safe_stop_time_s = {self.cfg.safe_stop_time_s} s')
            self.status = (f'safe stop: {self.fault_cause}; coarse braked, fine '
                           f'{self.fine_action.value}; {how}')
            self.run_end = RunEnd.SAFE_STOP
            self.end_tick = p.tick
            self.out.publish_event(GovernorEvent(EventKind.ABORTED, p.tick // self.nf,
                                                 speed_scale=0.0, cause=self.status), p.tick)
            self.check_end()
