"""Fine-stage node: PID with model feedforward tracking ref - y_s (eq. 1) every Tf."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import declare_config, declare_plant, declare_run_scope
from dualstage_common.ros_support import no_qos_events, qos_for, spin_node
from dualstage_fine.arrival_plan import warm_up_linear_program
from dualstage_fine.config import FinePidConfig
from dualstage_fine.reference_hold import ReferenceHold
from dualstage_fine.tracker import FineTracker
from dualstage_msgs.msg import CoarseCommand, FineCommand, FineReference, StageState


class FineNode(Node):
    """
    ROS adapter of dualstage_fine.tracker.FineTracker.

    Tick i is computed once its StageState, the FineReference samples of its coarse period
    (lockstep: and the next period's first one, the last tick's target one tick ahead; the
    governor publishes it with the period's own) and (lockstep, at the period's first tick)
    the period's CoarseCommand are there; the
    command carries the state's stamp. Ticks are processed in order; a state older than the
    last one computed is ignored and counted. Realtime (sim.mode): only the newest state is
    computed (older ones are skipped and counted), and the torque in use is the latest one
    received, updated when the period's command arrives, as the sim applies it.

    Governor gone: the governor publishes a period's references one period ahead, so if
    those of period k >= 1 are still missing fine_pid.ref_timeout_s (wall) after its first
    state arrived, they were lost (realtime: once the sim's state reports the governor
    silent, FAULT_GOVERNOR): from
    then on the node tracks its own held reference (dualstage_fine.reference_hold: the last
    sample brought to rest at the reference's acceleration limit) until the run ends.
    A duplicate of the state just answered is answered again with the same command (the sim
    re-publishes a state whose command it is still waiting for) and counted in `ignored`.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('fine', **kwargs)
        plant = declare_plant(self)
        cfg = FinePidConfig.from_params(declare_config(self, FinePidConfig, 'fine_pid.'),
                                        'fine node')
        self.tracker = FineTracker(plant, cfg)
        warm_up_linear_program()   # scipy's LP loaded before tick 0, not at an arrival
        self.ref_a_max_mps2 = (plant.ref_a_max_mps2('x'), plant.ref_a_max_mps2('y'))
        self.tf_s = plant.timing.tf_s
        self.hold: ReferenceHold | None = None
        self.hold_refs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.last_ref: tuple[np.ndarray, np.ndarray] | None = None
        self.last_cmd: FineCommand | None = None
        self.governor_silent = False
        self.ref_timeout_s = cfg.ref_timeout_s
        self.refs_awaited_since: float | None = None   # wall time a period began to wait
        self.nf = plant.timing.nf
        self.refs: dict[int, FineReference] = {}
        self.torques: dict[int, tuple[float, float]] = {}
        self.states: dict[int, StageState] = {}
        self.realtime = self.declare_parameter('sim.mode', 'lockstep').value == 'realtime'
        self.next_tick = 0
        self.period_k = -1
        self.last_torque = (0.0, 0.0)
        self.ignored = 0
        self.skipped = 0
        self.run = declare_run_scope(self)
        self.cmd_pub = self.run.publisher(self.create_publisher(
            FineCommand, topics.FINE_CMD, qos_for(topics.FINE_CMD)))
        self.create_subscription(FineReference, topics.REF,
                                 self.run.accept(topics.REF, self.on_ref), qos_for(topics.REF),
                                 event_callbacks=no_qos_events())
        self.create_subscription(StageState, topics.STATE,
                                 self.run.accept(topics.STATE, self.on_state),
                                 qos_for(topics.STATE),
                                 event_callbacks=no_qos_events())
        self.create_subscription(CoarseCommand, topics.COARSE_CMD,
                                 self.run.accept(topics.COARSE_CMD, self.on_coarse_cmd),
                                 qos_for(topics.COARSE_CMD),
                                 event_callbacks=no_qos_events())
        if not self.realtime:
            self.create_timer(0.02, self.check_lost_refs,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_ref(self, msg: FineReference) -> None:
        """Buffer a reference sample by tick."""
        if int(msg.step) < self.next_tick or int(msg.step) in self.refs:
            self.ignored += 1
            return
        self.refs[int(msg.step)] = msg
        self.try_ticks()

    def on_coarse_cmd(self, msg: CoarseCommand) -> None:
        """Keep the torque held over coarse period msg.step (for the coarse acceleration)."""
        k = int(msg.step)
        torque = (msg.torque_x_nm, msg.torque_y_nm)
        if self.realtime and k == self.period_k:
            # realtime: the sim applies a torque from the tick it arrives in
            self.tracker.torque_nm = torque
            self.last_torque = torque
        elif k > self.period_k:
            self.torques[k] = torque
        self.try_ticks()

    def on_state(self, msg: StageState) -> None:
        """Buffer the measured state of a tick; answer a duplicate of the last one again."""
        if int(msg.step) < self.next_tick or int(msg.step) in self.states:
            self.ignored += 1
            if self.last_cmd is not None and int(msg.step) == self.last_cmd.step:
                self.cmd_pub.publish(self.last_cmd)
            return
        if msg.fault == StageState.FAULT_GOVERNOR:
            self.governor_silent = True
        self.states[int(msg.step)] = msg
        self.try_ticks()

    def _skip_to_newest_state(self) -> None:
        """Realtime: a late fine command is useless; compute only the newest state."""
        newest = max(self.states)
        for old in [s for s in self.states if s < newest]:
            del self.states[old]
            self.skipped += 1
        for old in [s for s in self.refs if s < newest]:
            del self.refs[old]
        self.next_tick = max(self.next_tick, newest)

    def _begin_period(self, k: int) -> bool:
        """Start period k if its Nf ref samples and (lockstep) its torque are there."""
        period = [self.refs.get(k * self.nf + n) for n in range(self.nf)]
        offset = self.next_tick - k * self.nf
        refs_missing = any(r is None for r in period[offset:])
        nxt = self.refs.get((k + 1) * self.nf)
        # lockstep: the next period's first sample (published with this period's) is the
        # target of the last tick one tick ahead; without it only once the governor is gone
        next_missing = nxt is None and not self.realtime and not self.governor_silent
        if not refs_missing and not next_missing:
            self.refs_awaited_since = None
        if self.hold is None and refs_missing:
            if k == 0 or self.last_ref is None:
                return False        # period 0 is published with the first state
            if not self.governor_silent:
                if self.refs_awaited_since is None:
                    self.refs_awaited_since = time.perf_counter()
                return False        # late, not lost, until the timeout or the sim says so
            self.hold = ReferenceHold(self.last_ref[0], self.last_ref[1], self.ref_a_max_mps2,
                                      self.tf_s)
            self.get_logger().warning(f'no reference for period {k} (governor silent): '
                                      'holding the last reference')
        if self.hold is None and next_missing:
            if self.refs_awaited_since is None:
                self.refs_awaited_since = time.perf_counter()
            return False
        if k in self.torques:
            torque = self.torques.pop(k)
        elif self.realtime:
            torque = self.last_torque
        else:
            return False
        for old in [s for s in self.torques if s < k]:
            del self.torques[old]
        if self.hold is not None:
            pos, vel, acc = self.hold.samples(self.nf - offset)
            for n in range(self.nf - offset):
                self.hold_refs[self.next_tick + n] = (pos[n], vel[n])
            vel = np.vstack([np.repeat(vel[:1], offset, axis=0), vel])
            acc = np.vstack([np.repeat(acc[:1], offset, axis=0), acc])
            pos = np.vstack([np.repeat(pos[:1], offset, axis=0), pos])
            self.tracker.begin_period(vel, acc, torque, pos)   # last tick: extrapolated
        else:
            first = period[0] if period[0] is not None else period[offset]
            period = [r if r is not None else first for r in period]
            self.tracker.begin_period(
                np.array([r.velocity_mps for r in period]),
                np.array([r.acceleration_mps2 for r in period]), torque,
                np.array([r.position_m for r in period]),
                None if nxt is None else np.array(nxt.position_m),
                None if nxt is None else np.array(nxt.velocity_mps))
        self.period_k = k
        self.last_torque = torque
        self.refs_awaited_since = None
        return True

    def check_lost_refs(self) -> None:
        """Lockstep: a period's references missing for fine_pid.ref_timeout_s are lost."""
        if self.refs_awaited_since is None or self.governor_silent:
            return
        if time.perf_counter() - self.refs_awaited_since >= self.ref_timeout_s:
            self.governor_silent = True
            self.try_ticks()

    def try_ticks(self) -> None:
        """Compute every tick whose inputs are complete, in order."""
        if self.realtime and self.states:
            self._skip_to_newest_state()
        while self.next_tick in self.states:
            i = self.next_tick
            k, j = divmod(i, self.nf)
            if k != self.period_k:
                if not self._begin_period(k):
                    return
            elif self.hold is None and i not in self.refs:
                return
            if self.hold is not None:
                ref_pos, ref_vel = self.hold_refs.pop(i)
                self.refs.pop(i, None)
            else:
                ref = self.refs.pop(i)
                ref_pos, ref_vel = ref.position_m, ref.velocity_mps
                self.last_ref = (ref_pos, ref_vel)
            state = self.states.pop(i)
            cmd, _ = self.tracker.tick(
                j, ref_pos, ref_vel,
                (state.coarse_pos_x_m, state.coarse_pos_y_m),
                (state.coarse_vel_x_mps, state.coarse_vel_y_mps),
                (state.fine_pos_x_m, state.fine_pos_y_m),
                (state.fine_vel_x_mps, state.fine_vel_y_mps))
            out = FineCommand()
            out.header.stamp = state.header.stamp
            out.step = i
            out.u_x_m, out.u_y_m = float(cmd[0]), float(cmd[1])
            self.last_cmd = out
            self.cmd_pub.publish(out)
            self.next_tick = i + 1


def main(args: Sequence[str] | None = None) -> int:
    """Run the fine node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('fine', __doc__), args)
    return spin_node(FineNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
