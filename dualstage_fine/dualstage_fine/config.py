"""Fine-stage PID and feedforward parameters (group `fine_pid.*` of the params YAML)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dualstage_common.params import param_field, ParamGroup
from dualstage_common.params import validate_fields


@dataclass(frozen=True)
class FinePidConfig(ParamGroup):
    """
    Gains of the discrete PID on the fine-stage error and its feedforward and limits.

    The error is e = target - measured [m] with target = ref - y_s (eq. 1); the command u_f is
    a commanded position [m] (the input of eq. 6), so kp is dimensionless.
    """

    PREFIX: ClassVar[str] = 'fine_pid.'

    kp: float = param_field(0.5, 'proportional gain [m/m]', lb=0.0, ub=10.0)
    ki_per_s: float = param_field(200.0, 'integral gain [1/s] (FineController.step only: the '
                                  'exact one-step inverse needs none)', lb=0.0, ub=1e5)
    kd_s: float = param_field(1e-4, 'derivative gain [s]', lb=0.0, ub=1.0)
    derivative_filter_s: float = param_field(
        2e-3, 'time constant of the first-order filter on the derivative term [s]', lb=0.0,
        lb_open=True, ub=1.0)
    antiwindup_per_s: float = param_field(
        500.0, 'back-calculation gain 1/T_t bleeding the integrator while saturated [1/s]',
        lb=0.0, ub=1e6)
    feedforward: bool = param_field(
        True, 'add the model inverse: the exact one-step inverse of the ZOH fine plant onto '
        'the next tick\'s target (the tracker), or u = y + 2 zeta/w dy + ddy/w^2 on the '
        'target (FineController.step)')
    command_limit_scale: float = param_field(
        1.0, 'command clamp as a multiple of the largest command an admissible target needs '
        '(d_max,f + 2 zeta v_max,f / w + a_max,f / w^2) [-]', lb=0.0, lb_open=True, ub=10.0)
    ref_timeout_s: float = param_field(
        0.5, 'node, lockstep: wall time to wait for a period\'s references after its first '
        'state before holding the last reference (governor gone) [s]', lb=0.0, lb_open=True,
        ub=3600.0)

    def __post_init__(self) -> None:
        validate_fields(self)
