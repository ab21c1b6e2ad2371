"""Coarse MPC node: solves QP (25) every Ts and commands the coarse-stage torques."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_convert import coarse_horizon_of
from dualstage_common.ros_support import declare_config, declare_plant, declare_run_scope
from dualstage_common.ros_support import no_qos_events, qos_for, spin_node
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.mpc import applied_torques_nm, DualAxisMpc
from dualstage_msgs.msg import CoarseCommand, CoarseReference, StageState


class MpcNode(Node):
    """
    ROS adapter of dualstage_mpc.mpc.DualAxisMpc.

    Step k is solved once both the StageState of tick k Nf (x_s(k)) and the CoarseReference
    of step k are there; the command carries the state's stamp. Older steps are dropped.

    Losses: the governor publishes the horizon of step k one period ahead; if it is still not
    there mpc.ref_timeout_s (wall; realtime: at once) after the state of step k >= 1 arrived,
    it was lost: the
    step gets the safe action (previous plan shifted, status NO_REFERENCE;
    DualAxisMpc.without_reference). A state or
    reference of a step already done, or a duplicate, is ignored and counted (`ignored`); a
    duplicate of the state just answered is answered again with the same command (the sim
    re-publishes a state whose command it is still waiting for).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('mpc', **kwargs)
        plant = declare_plant(self)
        cfg = MpcConfig.from_params(declare_config(self, MpcConfig, 'mpc.'), 'mpc node')
        self.coarse_axes = tuple(plant.coarse)
        self.mpc = DualAxisMpc(plant.coarse, plant.timing, cfg)
        self.nf = plant.timing.nf
        self.states: dict[int, StageState] = {}
        self.refs: dict[int, CoarseReference] = {}
        self.last_k = -1
        self.ignored = 0
        self.lost_refs = 0
        # realtime (sim.mode): a horizon that is not there with its state is late, and a late
        # torque is a deadline miss: the step gets the safe action at once
        realtime = self.declare_parameter('sim.mode', 'lockstep').value == 'realtime'
        self.ref_timeout_s = 0.0 if realtime else cfg.ref_timeout_s
        self.waiting_since: dict[int, float] = {}   # step -> wall time its state arrived
        self.last_state_step = -1
        self.last_cmd: CoarseCommand | None = None
        self.run = declare_run_scope(self)
        self.cmd_pub = self.run.publisher(self.create_publisher(
            CoarseCommand, topics.COARSE_CMD, qos_for(topics.COARSE_CMD)))
        self.create_subscription(StageState, topics.STATE,
                                 self.run.accept(topics.STATE, self.on_state),
                                 qos_for(topics.STATE),
                                 event_callbacks=no_qos_events())
        self.create_subscription(CoarseReference, topics.COARSE_REF,
                                 self.run.accept(topics.COARSE_REF, self.on_coarse_ref),
                                 qos_for(topics.COARSE_REF),
                                 event_callbacks=no_qos_events())
        self.create_timer(0.02, self.check_lost_refs,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'solver {cfg.solver}, N = {plant.timing.horizon_n}')

    def on_state(self, msg: StageState) -> None:
        """Keep the state of each coarse step (tick k Nf)."""
        i = int(msg.step)
        if i <= self.last_state_step:
            self.ignored += 1
            if self.last_cmd is not None and i == self.last_k * self.nf:
                self.cmd_pub.publish(self.last_cmd)
            return
        self.last_state_step = i
        if i % self.nf != 0:
            return
        k = i // self.nf
        self._store(self.states, k, msg)
        if k >= 1 and k in self.states:
            self.waiting_since[k] = time.perf_counter()
            if self.ref_timeout_s == 0.0:
                self.check_lost_refs()

    def check_lost_refs(self) -> None:
        """Give a step whose horizon did not come within mpc.ref_timeout_s the safe action."""
        now = time.perf_counter()
        for k in [k for k, t in self.waiting_since.items() if now - t >= self.ref_timeout_s]:
            del self.waiting_since[k]
            if k in self.states and k not in self.refs and k > self.last_k:
                self.lost_refs += 1
                self.get_logger().warning(f'no coarse_ref for step {k} within '
                                          f'{self.ref_timeout_s} s: shifted plan')
                self.solve(k)

    def on_coarse_ref(self, msg: CoarseReference) -> None:
        """Keep the horizon of each coarse step."""
        self._store(self.refs, int(msg.step), msg)

    def _store(self, table: dict, k: int, msg) -> None:
        if k <= self.last_k or k in table:
            self.ignored += 1
            return
        table[k] = msg
        if k in self.states and k in self.refs:
            self.solve(k)

    def solve(self, k: int) -> None:
        """Solve step k and publish its command; forget everything older."""
        state = self.states.pop(k)
        ref = self.refs.pop(k, None)
        for table in (self.states, self.refs):
            for old in [s for s in table if s < k]:
                del table[old]
        self.last_k = k
        for old in [s for s in self.waiting_since if s <= k]:
            del self.waiting_since[old]
        x0 = np.array([[state.coarse_pos_x_m, state.coarse_vel_x_mps],
                       [state.coarse_pos_y_m, state.coarse_vel_y_mps]])
        if ref is None:
            rx, ry = self.mpc.without_reference(x0)
        else:
            rx, ry = self.mpc.solve(x0, coarse_horizon_of(ref))
        ux, uy = applied_torques_nm((rx, ry), self.coarse_axes)
        cmd = CoarseCommand()
        cmd.header.stamp = state.header.stamp
        cmd.step = k
        cmd.torque_x_nm, cmd.torque_y_nm = ux, uy
        cmd.status_x, cmd.status_y = int(rx.status), int(ry.status)
        cmd.iterations_x, cmd.iterations_y = int(rx.iterations), int(ry.iterations)
        cmd.solve_time_s = float(rx.solve_time_s + ry.solve_time_s)
        self.last_cmd = cmd
        self.cmd_pub.publish(cmd)


def main(args: Sequence[str] | None = None) -> int:
    """Run the mpc node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('mpc', __doc__), args)
    return spin_node(MpcNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
