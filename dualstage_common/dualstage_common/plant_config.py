"""Timing and per-axis plant parameters and limits shared by every core (eq. 2, 3, 5, 6)."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Generic, Mapping, TypeVar

from dualstage_common.params import config_from_params, config_keys, param_field, ParamError
from dualstage_common.params import validate_fields

T = TypeVar('T')
AXES = ('x', 'y')


@dataclass(frozen=True)
class TimingConfig:
    """Coarse period Ts, fine/coarse ratio Nf (eq. 2) and MPC horizon N."""

    ts_s: float = param_field(0.025, 'coarse sample period Ts [s] (paper: 0.025)', lb=0.0,
                              lb_open=True, ub=1.0)
    nf: int = param_field(25, 'fine ticks per coarse period, Tf = Ts/Nf (eq. 2)', lb=1,
                          ub=1000)
    horizon_n: int = param_field(40, 'MPC prediction horizon N [coarse steps] (paper: 40)',
                                 lb=1, ub=400)

    def __post_init__(self) -> None:
        validate_fields(self)

    @property
    def tf_s(self) -> float:
        """Fine sample period Tf = Ts / Nf [s]."""
        return self.ts_s / self.nf


@dataclass(frozen=True)
class CoarseAxisConfig:
    """
    One axis of the coarse XY table: J_s y'' + b_s y' = L u_s (eq. 3) and its limits (eq. 5).

    y is linear displacement [m], u the servo torque [N m], L the torque-to-force gain of the
    drive (2 pi / screw lead) [N per N m], J_s the lumped inertia as an equivalent mass [kg].
    """

    inertia_kg: float = param_field(30.0, 'J_s: lumped inertia as equivalent mass [kg]',
                                    lb=0.0, lb_open=True)
    damping_nspm: float = param_field(300.0, 'b_s: lumped viscous damping [N s/m]', lb=0.0)
    gain_n_per_nm: float = param_field(628.3185307179587,
                                       'L: torque-to-force gain, 2 pi / lead [N/(N m)]',
                                       lb=0.0, lb_open=True)
    u_max_nm: float = param_field(0.5, 'u_max,s: torque limit (5b) [N m]', lb=0.0,
                                  lb_open=True)
    stroke_m: float = param_field(0.25, 'd_max,s: stroke limit |y_s| (5a) [m]', lb=0.0,
                                  lb_open=True)
    v_max_mps: float = param_field(0.95, 'v_max,s: speed limit (5a) [m/s] (paper: 0.95)',
                                   lb=0.0, lb_open=True)

    def __post_init__(self) -> None:
        validate_fields(self)

    @property
    def accel_bound_mps2(self) -> float:
        """Bound on |y_s''| inside the limits: (L u_max + b_s v_max) / J_s [m/s^2]."""
        return (self.gain_n_per_nm * self.u_max_nm
                + self.damping_nspm * self.v_max_mps) / self.inertia_kg


@dataclass(frozen=True)
class FineAxisConfig:
    """
    One axis of the fine stage: Y_f = w^2 / (s^2 + 2 zeta w s + w^2) U_f (eq. 6), and limits.

    The input u_f is a commanded position [m] (beam deflection on the workpiece).
    """

    omega_radps: float = param_field(2 * math.pi * 100.0,
                                     'w_f: natural frequency of eq. 6 [rad/s]', lb=0.0,
                                     lb_open=True)
    zeta: float = param_field(0.7, 'zeta_f: damping ratio of eq. 6 [-]', lb=0.0,
                              lb_open=True, ub=10.0)
    stroke_m: float = param_field(0.01, 'd_max,f: fine stroke |ref - y_s| [m]', lb=0.0,
                                  lb_open=True)
    v_max_mps: float = param_field(3.0, 'v_max,f: fine speed limit [m/s]', lb=0.0,
                                   lb_open=True)
    a_max_mps2: float = param_field(100.0, 'a_max,f: fine acceleration limit [m/s^2]',
                                    lb=0.0, lb_open=True)

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class AxisPair(Generic[T]):
    """The same kind of object for the X and the Y axis."""

    x: T
    y: T

    def __iter__(self):
        """Iterate over (x, y)."""
        return iter((self.x, self.y))

    def __getitem__(self, index: int) -> T:
        """Return axis 0 (x) or 1 (y)."""
        return (self.x, self.y)[index]


@dataclass(frozen=True)
class PlantConfig:
    """Timing plus both axes of both stages: everything physical about the machine."""

    timing: TimingConfig
    coarse: AxisPair[CoarseAxisConfig]
    fine: AxisPair[FineAxisConfig]

    def __post_init__(self) -> None:
        ts = self.timing.ts_s
        for name, c, f in zip(AXES, self.coarse, self.fine):
            v_ref = f.v_max_mps - c.v_max_mps
            if v_ref <= 0.0:
                raise ParamError(
                    f'fine.{name}.v_max_mps ({f.v_max_mps}) must exceed coarse.{name}.v_max_mps'
                    f' ({c.v_max_mps}): the fine stage tracks ref - y_s')
            # the coarse acceleration bound comes from five keys: name them all, since any
            # of them may be the one that is off
            bound_keys = ', '.join(f'coarse.{name}.{k}' for k in (
                'gain_n_per_nm', 'u_max_nm', 'damping_nspm', 'v_max_mps', 'inertia_kg'))
            if f.a_max_mps2 <= c.accel_bound_mps2:
                raise ParamError(
                    f'fine.{name}.a_max_mps2 ({f.a_max_mps2}) must exceed the coarse '
                    f'acceleration bound (L u_max + b v_max) / J = {c.accel_bound_mps2:.3g} '
                    f'm/s^2 (from {bound_keys})')
            if self.stroke_bound_m(name) <= 0.0:
                margin = self.intersample_margin_m(name) + self.fine_intertick_margin_m(name)
                raise ParamError(
                    f'fine.{name}.stroke_m ({f.stroke_m}) is below the inter-sample margins '
                    f'a_bound Ts^2 / 8 + a_max,f Tf^2 / 8 = {margin:.3g} m (timing.ts_s = {ts} '
                    f's, timing.nf; a_bound from {bound_keys}; fine.{name}.a_max_mps2)')

    def axis_index(self, name: str) -> int:
        """Return 0 for 'x', 1 for 'y'."""
        return AXES.index(name)

    def intersample_margin_m(self, name: str) -> float:
        """
        Bound on how far y_s(t) leaves the chord between two coarse samples [m].

        |y_s''| <= a_bound gives |y_s(t) - chord(t)| <= a_bound Ts^2 / 8 (the error of the
        paper's linear inter-sample assumption, Sec. 3.1.2, used to tighten the stroke).
        """
        c = self.coarse[self.axis_index(name)]
        return c.accel_bound_mps2 * self.timing.ts_s ** 2 / 8.0

    def fine_intertick_margin_m(self, name: str) -> float:
        """
        Bound on how far the fine plant leaves its tick samples inside a tick [m].

        |y_f''| <= a_max,f gives |y_f(t)| <= max(|y_f(i)|, |y_f(i+1)|) + a_max,f Tf^2 / 8 (the
        bound dualstage_sim.metrics applies to the plant between ticks).
        """
        f = self.fine[self.axis_index(name)]
        return f.a_max_mps2 * self.timing.tf_s ** 2 / 8.0

    def stroke_bound_m(self, name: str) -> float:
        """
        Return d of eq. 19 and rows 25f-25i [m]: d_max,f less both inter-sample margins.

        The coarse one (y_s between coarse samples against its chord) and the fine one (the
        fine plant between fine ticks against its samples); docs/internals.md, chord form.
        """
        f = self.fine[self.axis_index(name)]
        return (f.stroke_m - self.intersample_margin_m(name)
                - self.fine_intertick_margin_m(name))

    def ref_v_max_mps(self, name: str) -> float:
        """Speed limit for ref so that |ref' - y_s'| <= v_max,f whatever the coarse does."""
        i = self.axis_index(name)
        return self.fine[i].v_max_mps - self.coarse[i].v_max_mps

    def ref_a_max_mps2(self, name: str) -> float:
        """Acceleration limit for ref so that |ref'' - y_s''| <= a_max,f."""
        i = self.axis_index(name)
        return self.fine[i].a_max_mps2 - self.coarse[i].accel_bound_mps2

    @classmethod
    def from_params(cls, flat: Mapping[str, Any], source: str = 'parameters') -> 'PlantConfig':
        """Build from flat params: timing.*, coarse.{x,y}.*, fine.{x,y}.*."""
        try:
            return cls(
                timing=config_from_params(TimingConfig, flat, 'timing.', source),
                coarse=AxisPair(*(config_from_params(CoarseAxisConfig, flat, f'coarse.{a}.',
                                                     source) for a in AXES)),
                fine=AxisPair(*(config_from_params(FineAxisConfig, flat, f'fine.{a}.', source)
                                for a in AXES)))
        except ParamError as exc:
            if str(exc).startswith(source):
                raise
            raise ParamError(f'{source}: {exc}') from exc

    @staticmethod
    def keys() -> list[str]:
        """Return every dotted parameter name PlantConfig reads."""
        keys = config_keys(TimingConfig, 'timing.')
        for a in AXES:
            keys += config_keys(CoarseAxisConfig, f'coarse.{a}.')
            keys += config_keys(FineAxisConfig, f'fine.{a}.')
        return keys
