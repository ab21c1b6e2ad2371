"""A scenario: every config of the machine and its controllers, read from ONE params YAML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from dualstage_common.params import config_to_params
from dualstage_common.params import load_params_yaml, ParamError, reject_unknown
from dualstage_common.pattern import load_pattern_csv, Pattern
from dualstage_common.plant_config import AXES, PlantConfig
from dualstage_fine.config import FinePidConfig
from dualstage_governor.config import GovernorConfig
from dualstage_governor.governor import pattern_reach_m
from dualstage_governor.visit_order import apply_visit_order
from dualstage_mpc.config import MpcConfig
from dualstage_sim.config import SimConfig


@dataclass(frozen=True)
class Scenario:
    """PlantConfig + GovernorConfig + MpcConfig + FinePidConfig + SimConfig, validated."""

    plant: PlantConfig
    governor: GovernorConfig
    mpc: MpcConfig
    fine_pid: FinePidConfig
    sim: SimConfig
    source: str = field(default='<defaults>', compare=False)

    def __post_init__(self) -> None:
        """
        Check what no single config can: the terminal box against the fine stroke.

        Ts a multiple of Tf needs no check: Tf = Ts / Nf with an integer Nf by construction.
        """
        for name in ('x', 'y'):
            fine = self.plant.fine[self.plant.axis_index(name)]
            d = self.plant.stroke_bound_m(name)
            if not self.governor.delta_pos_m < d:
                raise ParamError(
                    f'{self.source}: governor.delta_pos_m ({self.governor.delta_pos_m}) must be '
                    f'below fine.{name}.stroke_m ({fine.stroke_m}) minus the inter-sample '
                    f'margins (d = {d:.6g} m, eq. 19)')

    @staticmethod
    def keys() -> list[str]:
        """Return every dotted parameter name some config of the scenario reads."""
        return (PlantConfig.keys() + GovernorConfig.keys()
                + MpcConfig.keys() + FinePidConfig.keys() + SimConfig.keys())

    @classmethod
    def from_params(cls, flat: Mapping[str, Any], source: str = 'parameters') -> 'Scenario':
        """
        Build every config from flat dotted parameters; missing keys take the defaults.

        A key that no config reads is refused (a typo must not silently keep a default).
        """
        reject_unknown(flat, cls.keys(), source)
        return cls(plant=PlantConfig.from_params(flat, source),
                   governor=GovernorConfig.from_params(flat, source),
                   mpc=MpcConfig.from_params(flat, source),
                   fine_pid=FinePidConfig.from_params(flat, source),
                   sim=SimConfig.from_params(flat, source),
                   source=source)

    @classmethod
    def from_yaml(cls, path: str | Path) -> 'Scenario':
        """Read a ROS 2 params YAML (`/**: ros__parameters:`) and build the scenario."""
        return cls.from_params(load_params_yaml(path), source=str(path))

    @classmethod
    def defaults(cls) -> 'Scenario':
        """Return the scenario of the dataclass defaults."""
        return cls.from_params({}, source='<defaults>')

    def to_params(self) -> dict[str, Any]:
        """Return the flat dotted parameters of every config (round-trips from_params)."""
        flat: dict[str, Any] = {}
        flat.update(config_to_params(self.plant.timing, 'timing.'))
        for name, c, f in zip(AXES, self.plant.coarse, self.plant.fine):
            flat.update(config_to_params(c, f'coarse.{name}.'))
            flat.update(config_to_params(f, f'fine.{name}.'))
        for group in (self.governor, self.mpc, self.fine_pid, self.sim):
            flat.update(config_to_params(group, group.PREFIX))
        return flat

    @property
    def reach_m(self) -> tuple[float, float]:
        """
        Largest |target| per axis (x, y) [m] this scenario accepts.

        The smaller of the machine's reach (coarse stroke plus fine stroke) and the governor's
        (coarse stroke minus delta_pos: ys_bar rests on every target and its terminal box
        must lie inside the coarse stroke), so a pattern is refused at load time, with its
        row, rather than by the governor later.
        """
        governor = pattern_reach_m(self.plant, self.governor)
        return tuple(min(c.stroke_m + f.stroke_m, g)  # type: ignore[return-value]
                     for c, f, g in zip(self.plant.coarse, self.plant.fine, governor))

    def load_pattern(self, path: str | Path) -> Pattern:
        """
        Read a pattern CSV, refusing targets outside this machine's reach.

        The targets come in the order the governor visits them (governor.visit_order), each
        with its index in the file (Pattern.file_index).
        """
        return self.visit_order(load_pattern_csv(path, reach_m=self.reach_m))

    def visit_order(self, pattern: Pattern) -> Pattern:
        """Return the pattern in the governor's visiting order (a no-op if already so)."""
        return apply_visit_order(pattern, self.plant, self.governor)
