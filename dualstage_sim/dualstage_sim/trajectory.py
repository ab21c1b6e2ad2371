"""
A run's trajectory: one typed record shared by the offline loop and the recordings.

`closed_loop.run` (the plants' own samples) and `recording.trajectory_from_messages` (the
messages of a graph run) both fill a `TrajectoryBuilder` tick by tick and step by step; what
they build is a frozen `Trajectory` of named numpy arrays, which `metrics`, `report_plots`,
`report` and the bench scripts read. It is saved as trajectory.npz (one array per field; the
scalars as 0-d arrays) and read back by `load_trajectory`, which names the file and the
field that is missing or malformed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from dualstage_common import fine_model
from dualstage_common.horizon import GovernorStatus
from dualstage_common.pattern import Pattern
from dualstage_common.plant_config import FineAxisConfig

TRAJECTORY_FILE = 'trajectory.npz'

# Per fine tick i (shape (n, 2), x and y): the state at the start of the tick and what was
# applied during it.
TICK_CHANNELS = (
    'ref_pos_m', 'ref_vel_mps', 'ref_acc_mps2', 'coarse_pos_m', 'coarse_vel_mps',
    'coarse_acc_mps2', 'torque_nm', 'coarse_peak_speed_mps', 'fine_pos_m', 'fine_vel_mps',
    'fine_acc_mps2', 'fine_cmd_m', 'fine_peak_speed_mps', 'fine_peak_acc_mps2')
# Per coarse step k: (m,) or (m, 2) when per axis.
STEP_CHANNELS = ('step_k', 'governor_status', 'speed_scale', 'mpc_ok', 'mpc_iterations',
                 'mpc_solve_s', 'step_compute_s', 'stroke_bound_m', 'ys_bar_next_m')
STEP_PAIRS = ('mpc_ok', 'mpc_iterations', 'mpc_solve_s', 'stroke_bound_m', 'ys_bar_next_m')
LIMIT_PAIRS = ('coarse_u_max_nm', 'coarse_v_max_mps', 'coarse_stroke_m', 'fine_stroke_m',
               'fine_v_max_mps', 'fine_a_max_mps2')
SCALARS = {'ts_s': float, 'tf_s': float, 'target_tol_m': float, 'status_slowed': int,
           'status_fallback': int}


class TrajectoryError(ValueError):
    """A trajectory whose arrays are missing or do not fit together (names the field)."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """
    A run sampled at every fine tick Tf and every coarse step Ts, with its limits.

    Tick channels (n, 2): ref_pos_m, ref_vel_mps, ref_acc_mps2 (the governor's ref at tick
    i); coarse_pos_m, coarse_vel_mps (y_s, y_s' at the tick's start); coarse_acc_mps2 (eq. 3
    under the held torque); torque_nm (held over the tick, ZOH); coarse_peak_speed_mps
    (largest |y_s'| over the tick); fine_pos_m, fine_vel_mps (y_f, y_f'); fine_acc_mps2
    (eq. 6 at the tick's start under the tick's command); fine_cmd_m (held over the tick);
    fine_peak_speed_mps, fine_peak_acc_mps2 (largest over the tick). Step channels: step_k,
    governor_status (GovernorStatus), speed_scale (m,); mpc_ok, mpc_iterations, mpc_solve_s
    [s], stroke_bound_m (d), ys_bar_next_m (ys_bar(k+1)) (m, 2); step_compute_s [s] (m,).
    Times t_s (n,), step_t_s (m,); the pattern targets_m (p, 2), dwell_s (p,) in visit order
    and visit_order (p,), the index in the pattern file of each target visited
    (Pattern.file_index; 0, 1, ... for governor.visit_order given and for files written
    before the field existed); the limits (2,) per axis; ts_s, tf_s [s], target_tol_m [m];
    the governor's status values.
    """

    t_s: np.ndarray
    step_t_s: np.ndarray
    ref_pos_m: np.ndarray
    ref_vel_mps: np.ndarray
    ref_acc_mps2: np.ndarray
    coarse_pos_m: np.ndarray
    coarse_vel_mps: np.ndarray
    coarse_acc_mps2: np.ndarray
    torque_nm: np.ndarray
    coarse_peak_speed_mps: np.ndarray
    fine_pos_m: np.ndarray
    fine_vel_mps: np.ndarray
    fine_acc_mps2: np.ndarray
    fine_cmd_m: np.ndarray
    fine_peak_speed_mps: np.ndarray
    fine_peak_acc_mps2: np.ndarray
    step_k: np.ndarray
    governor_status: np.ndarray
    speed_scale: np.ndarray
    mpc_ok: np.ndarray
    mpc_iterations: np.ndarray
    mpc_solve_s: np.ndarray
    step_compute_s: np.ndarray
    stroke_bound_m: np.ndarray
    ys_bar_next_m: np.ndarray
    targets_m: np.ndarray
    dwell_s: np.ndarray
    coarse_u_max_nm: np.ndarray
    coarse_v_max_mps: np.ndarray
    coarse_stroke_m: np.ndarray
    fine_stroke_m: np.ndarray
    fine_v_max_mps: np.ndarray
    fine_a_max_mps2: np.ndarray
    ts_s: float
    tf_s: float
    target_tol_m: float
    status_slowed: int = int(GovernorStatus.SLOWED)
    status_fallback: int = int(GovernorStatus.FALLBACK)
    visit_order: np.ndarray | None = None

    FIELDS: ClassVar[tuple[str, ...]] = ()     # filled below: every field name, in order

    def __post_init__(self) -> None:
        n, m = np.shape(self.t_s)[0], np.shape(self.step_t_s)[0]
        for name in TICK_CHANNELS:
            self._check(name, (n, 2))
        for name in STEP_CHANNELS:
            self._check(name, (m, 2) if name in STEP_PAIRS else (m,))
        for name in LIMIT_PAIRS:
            self._check(name, (2,))
        self._check('targets_m', (np.shape(self.dwell_s)[0], 2))
        p = np.shape(self.dwell_s)[0]
        order = np.arange(p) if self.visit_order is None else np.asarray(self.visit_order)
        object.__setattr__(self, 'visit_order', order)
        self._check('visit_order', (p,))
        if p and (not np.issubdtype(order.dtype, np.integer)
                  or not np.array_equal(np.sort(order), np.arange(p))):
            raise TrajectoryError(f'visit_order: not a permutation of 0..{p - 1}')
        for name, kind in SCALARS.items():
            object.__setattr__(self, name, kind(getattr(self, name)))

    def _check(self, name: str, shape: tuple[int, ...]) -> None:
        if np.shape(getattr(self, name)) != shape:
            raise TrajectoryError(f'{name}: shape {np.shape(getattr(self, name))}, expected '
                                  f'{shape}')

    @property
    def ticks(self) -> int:
        """Return the number of fine ticks n."""
        return int(self.t_s.shape[0])

    def __getitem__(self, name: str) -> Any:
        """Return the field `name` (the npz key): the cores read a Trajectory or a dict alike."""
        if name not in self.FIELDS:
            raise KeyError(name)
        return getattr(self, name)

    def __contains__(self, name: object) -> bool:
        """Return True if `name` is one of the fields."""
        return name in self.FIELDS

    def arrays(self) -> dict[str, np.ndarray]:
        """Return every field as a numpy array (scalars 0-d), the contents of the npz file."""
        return {name: np.asarray(getattr(self, name)) for name in self.FIELDS}

    @classmethod
    def from_arrays(cls, data: Mapping[str, Any], source: str = 'trajectory') -> Trajectory:
        """Return the Trajectory of named arrays (a loaded npz); TrajectoryError names source."""
        missing = [name for name in cls.FIELDS if name not in data
                   and name not in ('status_slowed', 'status_fallback', 'visit_order')]
        if missing:
            raise TrajectoryError(f'{source}: missing {", ".join(missing)}')
        values = {name: np.asarray(data[name]) for name in cls.FIELDS if name in data}
        try:
            return cls(**values)
        except (TrajectoryError, TypeError, ValueError) as exc:
            raise TrajectoryError(f'{source}: {exc}') from None

    def save(self, path: str | Path) -> Path:
        """Write the trajectory to path (npz, compressed); return the path."""
        path = Path(path)
        np.savez_compressed(path, **self.arrays())
        return path

    def with_sampled_peaks(self) -> Trajectory:
        """Return a copy whose per-tick peaks are the sampled values (what messages give)."""
        return dataclasses.replace(self, coarse_peak_speed_mps=np.abs(self.coarse_vel_mps),
                                   fine_peak_speed_mps=np.abs(self.fine_vel_mps),
                                   fine_peak_acc_mps2=np.abs(self.fine_acc_mps2))


Trajectory.FIELDS = tuple(f.name for f in dataclasses.fields(Trajectory))


def fine_accelerations_mps2(axes: Sequence[FineAxisConfig], pos_m: Sequence[float],
                            vel_mps: Sequence[float],
                            cmd_m: Sequence[float]) -> tuple[float, ...]:
    """Return the fine stage's y_f'' (x, y) [m/s^2] of eq. 6 at (pos, vel) under cmd_m."""
    return tuple(fine_model.acceleration_mps2(a, p, v, u)
                 for a, p, v, u in zip(axes, pos_m, vel_mps, cmd_m))


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory.npz (a file, or a folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORY_FILE
    with np.load(path, allow_pickle=False) as data:
        return Trajectory.from_arrays({k: data[k] for k in data.files}, str(path))


class TrajectoryBuilder:
    """Collects a run tick by tick and step by step, then builds its Trajectory."""

    def __init__(self) -> None:
        self.ticks: dict[str, list[tuple[float, float]]] = {c: [] for c in TICK_CHANNELS}
        self.steps: dict[str, list[Any]] = {c: [] for c in STEP_CHANNELS}

    def add_step(self, *, step_k: int, governor_status: int, speed_scale: float,
                 mpc_ok: Sequence[bool], mpc_iterations: Sequence[int],
                 mpc_solve_s: Sequence[float], step_compute_s: float,
                 stroke_bound_m: Sequence[float], ys_bar_next_m: Sequence[float]) -> None:
        """Append one coarse step (per-axis values as (x, y))."""
        for name, value in (('step_k', step_k), ('governor_status', governor_status),
                            ('speed_scale', speed_scale), ('mpc_ok', mpc_ok),
                            ('mpc_iterations', mpc_iterations), ('mpc_solve_s', mpc_solve_s),
                            ('step_compute_s', step_compute_s),
                            ('stroke_bound_m', stroke_bound_m),
                            ('ys_bar_next_m', ys_bar_next_m)):
            self.steps[name].append(value)

    def add_tick(self, **channels: Sequence[float]) -> None:
        """Append one fine tick: every name of TICK_CHANNELS as a keyword, values (x, y)."""
        if channels.keys() != self.ticks.keys():
            wrong = sorted(set(channels) ^ set(self.ticks))
            raise TypeError(f'add_tick: missing or unknown channels {wrong}')
        for name, value in channels.items():
            self.ticks[name].append(value)

    def keep_steps(self, steps: int, nf: int) -> None:
        """Drop everything after the first `steps` whole coarse periods (nf ticks each)."""
        for rows in self.ticks.values():
            del rows[steps * nf:]
        for rows in self.steps.values():
            del rows[steps:]

    def build(self, scenario: Any, pattern: Pattern) -> Trajectory:
        """Return the Trajectory of what was added, with the scenario's limits and pattern."""
        plant = scenario.plant
        n = len(self.ticks['ref_pos_m'])
        m = len(self.steps['step_k'])

        def pairs(rows: list, dtype: type) -> np.ndarray:
            return np.array(rows, dtype=dtype).reshape(len(rows), 2)

        def axes(values: Sequence[float]) -> np.ndarray:
            return np.array(values, dtype=float)

        s = self.steps
        return Trajectory(
            t_s=np.arange(n) * plant.timing.tf_s,
            step_t_s=np.arange(m) * plant.timing.ts_s,
            **{name: pairs(rows, float) for name, rows in self.ticks.items()},
            step_k=np.array(s['step_k'], dtype=int),
            governor_status=np.array(s['governor_status'], dtype=int),
            speed_scale=np.array(s['speed_scale'], dtype=float),
            mpc_ok=pairs(s['mpc_ok'], bool),
            mpc_iterations=pairs(s['mpc_iterations'], int),
            mpc_solve_s=pairs(s['mpc_solve_s'], float),
            step_compute_s=np.array(s['step_compute_s'], dtype=float),
            stroke_bound_m=pairs(s['stroke_bound_m'], float),
            ys_bar_next_m=pairs(s['ys_bar_next_m'], float),
            targets_m=np.asarray(pattern.targets_m, dtype=float).reshape(-1, 2),
            dwell_s=np.asarray(pattern.dwell_s, dtype=float),
            visit_order=np.asarray(pattern.file_index, dtype=int),
            coarse_u_max_nm=axes([c.u_max_nm for c in plant.coarse]),
            coarse_v_max_mps=axes([c.v_max_mps for c in plant.coarse]),
            coarse_stroke_m=axes([c.stroke_m for c in plant.coarse]),
            fine_stroke_m=axes([f.stroke_m for f in plant.fine]),
            fine_v_max_mps=axes([f.v_max_mps for f in plant.fine]),
            fine_a_max_mps2=axes([f.a_max_mps2 for f in plant.fine]),
            ts_s=plant.timing.ts_s, tf_s=plant.timing.tf_s,
            target_tol_m=scenario.sim.target_tol_m,
            status_slowed=int(GovernorStatus.SLOWED),
            status_fallback=int(GovernorStatus.FALLBACK))
