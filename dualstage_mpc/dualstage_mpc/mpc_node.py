"""Coarse MPC node: solves QP (25) every Ts and commands the coarse-stage torques."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from rclpy.node import Node

from dualstage_common import topics
from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_convert import coarse_horizon_of
from dualstage_common.ros_support import declare_config, declare_plant, qos_for, spin_node
from dualstage_mpc.config import MpcConfig
from dualstage_mpc.mpc import applied_torques_nm, DualAxisMpc
from dualstage_msgs.msg import CoarseCommand, CoarseReference, StageState


class MpcNode(Node):
    """
    ROS adapter of dualstage_mpc.mpc.DualAxisMpc.

    Step k is solved once both the StageState of tick k Nf (x_s(k)) and the CoarseReference
    of step k are there; the command carries the state's stamp. Older steps are dropped.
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
        self.cmd_pub = self.create_publisher(
            CoarseCommand, topics.COARSE_CMD, qos_for(topics.COARSE_CMD))
        self.create_subscription(StageState, topics.STATE, self.on_state,
                                 qos_for(topics.STATE))
        self.create_subscription(CoarseReference, topics.COARSE_REF, self.on_coarse_ref,
                                 qos_for(topics.COARSE_REF))
        self.get_logger().info(f'solver {cfg.solver}, N = {plant.timing.horizon_n}')

    def on_state(self, msg: StageState) -> None:
        """Keep the state of each coarse step (tick k Nf)."""
        i = int(msg.step)
        if i % self.nf == 0:
            self._store(self.states, i // self.nf, msg)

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
        ref = self.refs.pop(k)
        for table in (self.states, self.refs):
            for old in [s for s in table if s < k]:
                del table[old]
        self.last_k = k
        x0 = np.array([[state.coarse_pos_x_m, state.coarse_vel_x_mps],
                       [state.coarse_pos_y_m, state.coarse_vel_y_mps]])
        rx, ry = self.mpc.solve(x0, coarse_horizon_of(ref))
        ux, uy = applied_torques_nm((rx, ry), self.coarse_axes)
        cmd = CoarseCommand()
        cmd.header.stamp = state.header.stamp
        cmd.step = k
        cmd.torque_x_nm, cmd.torque_y_nm = ux, uy
        cmd.status_x, cmd.status_y = int(rx.status), int(ry.status)
        cmd.iterations_x, cmd.iterations_y = int(rx.iterations), int(ry.iterations)
        cmd.solve_time_s = float(rx.solve_time_s + ry.solve_time_s)
        self.cmd_pub.publish(cmd)


def main(args: Sequence[str] | None = None) -> int:
    """Run the mpc node; `--help` answers without starting ROS."""
    _, ros_argv = parse_args(make_parser('mpc', __doc__), args)
    return spin_node(MpcNode, ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
