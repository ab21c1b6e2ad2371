"""Simulation parameters (group `sim.*` of the params YAML)."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import ClassVar

from dualstage_common.params import param_field, ParamError, ParamGroup
from dualstage_common.params import validate_fields
from dualstage_common.start_gate import DEFAULT_START_NODES, DEFAULT_START_SUBSCRIBERS
from dualstage_common.start_gate import listed_nodes, start_node_names


@dataclass(frozen=True)
class SimConfig(ParamGroup):
    """How the plants are integrated, how time advances and when a run ends."""

    PREFIX: ClassVar[str] = 'sim.'

    mode: str = param_field('lockstep', 'lockstep: advance a tick once its commands arrived; '
                            'realtime: paced by the wall clock at 1/Tf, latest command held',
                            choices=('lockstep', 'realtime'))
    substeps: int = param_field(1, 'exact ZOH substeps per fine tick Tf (samples the motion '
                                'inside a tick for the peak checks)', lb=1, ub=1000)
    max_run_time_s: float = param_field(120.0, 'simulated time after which a run is stopped '
                                        'unfinished [s]', lb=0.0, lb_open=True)
    settle_time_s: float = param_field(0.05, 'simulated time kept after the governor reports '
                                       'FINISHED [s]', lb=0.0)
    target_tol_m: float = param_field(1e-5, 'beam tolerance |ref - (y_s + y_f)| for a target '
                                      'to count as reached [m]', lb=0.0, lb_open=True)
    lockstep_timeout_s: float = param_field(2.0, 'lockstep: wall time the sim waits for the '
                                            'commands of a tick before it declares the '
                                            'missing stream silent and stops safely [s]',
                                            lb=0.0, lb_open=True)
    resend_after_s: float = param_field(0.2, 'lockstep: wall time after which the sim publishes '
                                        'the state it waits on again (a lost state is '
                                        're-delivered; receivers ignore and count duplicates, '
                                        'and answer them with their command again) [s]',
                                        lb=0.0, lb_open=True)
    watchdog_s: float = param_field(0.5, 'realtime: wall time without any coarse_cmd or '
                                    'fine_cmd after which that stream is declared silent and '
                                    'the sim stops safely; counted from the first fine_cmd [s]',
                                    lb=0.0, lb_open=True)
    governor_watchdog_s: float = param_field(1.0, 'realtime: wall time without any coarse_ref '
                                             'after which the governor is declared silent '
                                             '(a late horizon is already covered by the '
                                             'MPC\'s shifted plan and the fine hold) [s]',
                                             lb=0.0, lb_open=True)
    safe_stop_time_s: float = param_field(1.0, 'simulated time a safe stop runs at most before '
                                          'the run ends (it ends earlier once both stages '
                                          'rest) [s]', lb=0.0, lb_open=True)
    start_nodes: str = param_field(DEFAULT_START_NODES, 'comma-separated names of '
                                   'the nodes that must subscribe to /dualstage/state, in '
                                   'order, before tick 0 (the first sim.start_subscribers '
                                   'of them are waited for; another subscriber, e.g. a '
                                   'plotting tool, never counts)')
    start_subscribers: int = param_field(DEFAULT_START_SUBSCRIBERS, 'how many of sim.start_nodes (the first ones) the '
                                         'sim waits for before tick 0: 3 the controllers, 4 '
                                         'with the recorder (bringup)', lb=0, ub=100)
    start_timeout_s: float = param_field(60.0, 'wall time the sim waits for its '
                                         'start_subscribers before it ends the run unstarted '
                                         '[s]', lb=0.0, lb_open=True)
    deadline_s: float = param_field(0.0, 'realtime: a command arriving later than this after '
                                    'its tick is a deadline miss; 0 means one period (Tf for '
                                    'fine, Ts for coarse commands) [s]', lb=0.0)
    preflight: bool = param_field(True, 'sim node: predict the run offline at load '
                                  '(dualstage_sim.preflight) and refuse the pattern before '
                                  'tick 0 if the predicted run misses a target or breaks a '
                                  'limit')
    clock_period_ticks: int = param_field(1, 'publish /clock every this many fine ticks (1: '
                                          'at 1/Tf); the nodes compute from header stamps, '
                                          'ROS time serves only their logs', lb=1, ub=1000)

    def __post_init__(self) -> None:
        validate_fields(self)
        names = self.listed_start_nodes
        if any(not n or any(c.isspace() for c in n) for n in names):
            raise ParamError(f'SimConfig.start_nodes: {self.start_nodes!r} is not a '
                             'comma-separated list of node names')
        if self.start_subscribers > len(names):
            raise ParamError(f'SimConfig.start_subscribers: {self.start_subscribers} is more '
                             f'than the {len(names)} names of sim.start_nodes '
                             f'({self.start_nodes!r})')

    @property
    def listed_start_nodes(self) -> tuple[str, ...]:
        """Return every name of start_nodes (empty for an empty string)."""
        return listed_nodes(self.start_nodes)

    @property
    def start_node_names(self) -> tuple[str, ...]:
        """Return the nodes the sim waits for before tick 0: the first start_subscribers."""
        return start_node_names(self.start_nodes, self.start_subscribers)

    def max_steps(self, ts_s: float) -> int:
        """Return the number of coarse steps after which a run stops unfinished."""
        return int(math.ceil(self.max_run_time_s / ts_s))

    def settle_steps(self, ts_s: float) -> int:
        """Return the coarse steps run after the step at which the governor FINISHED."""
        return int(math.ceil(self.settle_time_s / ts_s))
