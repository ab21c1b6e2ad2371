"""
Visiting order of a pattern's targets (governor.visit_order): as given, or optimized.

'optimized' reorders the targets into an open path that starts at the file's first target
(the machine starts at rest there), visits every target once and does not return, and that
minimises the sum of the move times of MoveTimeModel: a model of the dual-stage machine in
which a move within the fine field is cheap.

Move time model (per axis a, distance D_a = |P_a(j) - P_a(i)|; both axes of a move arrive
together (eq. 9), so a move takes the longer of its two axis times):

    T_a(D) = max(T_bb(D; v_ref,a, a_ref,a), T_bb(max(D - w_a, 0); v_c,a, a_c,a))

- T_bb(D; v, a) is the rest-to-rest bang-bang time of eq. 8: 2 sqrt(D / a) if D <= v^2 / a,
  else D / v + v / a.
- The first term is the fine-stage time: ref at its own limits v_ref = v_max,f - v_max,s and
  a_ref = a_max,f - a_bound,s (PlantConfig.ref_v_max_mps, ref_a_max_mps2), which is all a
  move inside the fine field needs.
- The second term is the coarse-limited time: the beam may lead the coarse stage by the
  usable fine field w = d - delta_pos (eq. 19: d = d_max,f - a_bound,s Ts^2 / 8, the
  tightened stroke), so the coarse stage must cover D - w at its own limits: v_c the coarse
  speed the governor lets ys_bar follow (min(v_max,s, the steady cruise eq. 19 admits,
  (d - delta_pos) / Ts, when governor.cruise_cap_factor is on) and a_c = L u_max,s / J_s,
  the acceleration of the full torque from rest.
A move within the field (D <= w on both axes) thus costs its fine-stage time (~16 ms for
5 mm with the defaults); a longer one about its distance over the coarse cruise speed.
Dwells and the per-move overheads of the governor (the FIR lag, stopping tails) are the same
for every order and are left out. The model is symmetric, T(i, j) = T(j, i).

The route library is OR-Tools' routing solver (ortools.constraint_solver, Apache-2.0; chosen
over LKH-3 through elkai and fast-tsp by measurement: bench/visit_order.py, docs/internals.md).
A fixed start and a free end are its native start and end nodes (the end a dummy node
reached from every target at zero cost). Each of FIRST_SOLUTIONS is improved by local search
to a local minimum (greedy descent, no time limit), the cheapest path wins, so the same
input gives the same order on every machine, however busy. An order is only taken if its
cost under the model is below the given order's.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dualstage_common.pattern import Pattern
from dualstage_common.plant_config import AXES, PlantConfig
from dualstage_governor.config import GovernorConfig

COST_UNIT_S = 1e-6   # [s] the solver's integer arc costs count microseconds


def bang_bang_time_s(distance_m: np.ndarray, v_max_mps: float,
                     a_max_mps2: float) -> np.ndarray:
    """Return the rest-to-rest time of eq. 8 [s] over each distance (array, >= 0) [m]."""
    d = np.asarray(distance_m, dtype=float)
    reach = v_max_mps * v_max_mps / a_max_mps2   # distance below which v_max is not reached
    return np.where(d <= reach, 2.0 * np.sqrt(d / a_max_mps2),
                    d / v_max_mps + v_max_mps / a_max_mps2)


@dataclass(frozen=True)
class MoveTimeModel:
    """The move time of the dual-stage machine per axis (module docstring); SI units."""

    fine_v_mps: tuple[float, float]      # v_ref per axis [m/s]
    fine_a_mps2: tuple[float, float]     # a_ref per axis [m/s^2]
    coarse_v_mps: tuple[float, float]    # coarse cruise speed per axis [m/s]
    coarse_a_mps2: tuple[float, float]   # L u_max / J per axis [m/s^2]
    field_m: tuple[float, float]         # usable fine field d - delta_pos per axis [m]

    def __post_init__(self) -> None:
        for name in ('fine_v_mps', 'fine_a_mps2', 'coarse_v_mps', 'coarse_a_mps2'):
            values = getattr(self, name)
            if len(values) != 2 or not all(v > 0 and math.isfinite(v) for v in values):
                raise ValueError(f'MoveTimeModel.{name}: two positive values, got {values!r}')
        if len(self.field_m) != 2 or not all(w >= 0 and math.isfinite(w)
                                             for w in self.field_m):
            raise ValueError(f'MoveTimeModel.field_m: two values >= 0, got {self.field_m!r}')

    @classmethod
    def from_plant(cls, plant: PlantConfig, delta_pos_m: float,
                   cruise_cap_factor: float = 1.0) -> 'MoveTimeModel':
        """Build the model of a machine; cruise_cap_factor as GovernorConfig's (0: off)."""
        ts = plant.timing.ts_s
        fine_v, fine_a, coarse_v, coarse_a, field = [], [], [], [], []
        for i, name in enumerate(AXES):
            c, f = plant.coarse[i], plant.fine[i]
            d = plant.stroke_bound_m(name)                        # eq. 19's d
            w = max(0.0, d - delta_pos_m)
            v_c = c.v_max_mps
            if cruise_cap_factor > 0.0 and w > 0.0:
                v_c = min(v_c, cruise_cap_factor * w / ts)
            fine_v.append(plant.ref_v_max_mps(name))
            fine_a.append(plant.ref_a_max_mps2(name))
            coarse_v.append(v_c)
            coarse_a.append(c.gain_n_per_nm * c.u_max_nm / c.inertia_kg)
            field.append(w)
        return cls(tuple(fine_v), tuple(fine_a), tuple(coarse_v), tuple(coarse_a),
                   tuple(field))

    def move_time_s(self, delta_m: np.ndarray) -> np.ndarray:
        """Return the move time [s] of each (..., 2) axis displacement [m]."""
        dist = np.abs(np.asarray(delta_m, dtype=float))
        axis_times = []
        for a in range(2):
            d = dist[..., a]
            fine = bang_bang_time_s(d, self.fine_v_mps[a], self.fine_a_mps2[a])
            coarse = bang_bang_time_s(np.maximum(d - self.field_m[a], 0.0),
                                      self.coarse_v_mps[a], self.coarse_a_mps2[a])
            axis_times.append(np.maximum(fine, coarse))
        return np.maximum(axis_times[0], axis_times[1])

    def matrix_s(self, targets_m: np.ndarray) -> np.ndarray:
        """Return the (M, M) move times [s] between every two targets (M, 2) [m]."""
        t = np.asarray(targets_m, dtype=float)
        return self.move_time_s(t[:, None, :] - t[None, :, :])


def path_cost_s(cost_s: np.ndarray, order: np.ndarray) -> float:
    """Return the cost [s] of visiting the targets in `order` (an open path)."""
    o = np.asarray(order, dtype=int)
    return float(np.sum(cost_s[o[:-1], o[1:]]))


# First solutions tried (OR-Tools FirstSolutionStrategy names), each improved by greedy
# descent; the cheapest path wins (ties: the earlier strategy). Measured on the shipped
# patterns and random ones of 40-150 points (bench/visit_order.py): the best of these is
# within 0-3 % of LKH-3's tour, each strategy alone up to 18 % above it.
FIRST_SOLUTIONS = ('PATH_CHEAPEST_ARC', 'SAVINGS', 'CHRISTOFIDES', 'GLOBAL_CHEAPEST_ARC',
                   'PARALLEL_CHEAPEST_INSERTION')


def _solve_open_path(cost_s: np.ndarray, first_solution: str) -> np.ndarray:
    """Return an open path over every node from node 0 (OR-Tools' routing solver)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    m = cost_s.shape[0]
    arcs = np.zeros((m + 1, m + 1), dtype=np.int64)    # node m: the dummy end, free arrival
    arcs[:m, :m] = np.rint(cost_s / COST_UNIT_S)
    manager = pywrapcp.RoutingIndexManager(m + 1, 1, [0], [m])
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(arcs.tolist()))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy,
                                             first_solution)
    params.local_search_metaheuristic = \
        routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    solution = routing.SolveWithParameters(params)
    if solution is None:                              # cannot happen: every arc exists
        raise RuntimeError(f'visit_order: the route solver found no path ({first_solution})')
    order, index = [], routing.Start(0)
    while not routing.IsEnd(index):
        order.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    return np.array(order, dtype=int)


def optimized_order(targets_m: np.ndarray, model: MoveTimeModel) -> np.ndarray:
    """
    Return a visiting order (a permutation of range(M) starting at 0) of the targets.

    The order minimises the model's path cost as far as the route solver finds; it is never
    costlier than the given order (which is returned when the solver finds nothing better),
    and the same targets give the same order.
    """
    t = np.asarray(targets_m, dtype=float)
    if t.shape[0] <= 2:
        return np.arange(t.shape[0])
    return order_for_costs(model.matrix_s(t))


def order_for_costs(cost_s: np.ndarray) -> np.ndarray:
    """Return the cheapest open path from node 0 of FIRST_SOLUTIONS and the given order."""
    m = cost_s.shape[0]
    given = np.arange(m)
    best, best_cost = given, path_cost_s(cost_s, given)
    for first in FIRST_SOLUTIONS:
        order = _solve_open_path(cost_s, first)
        if (order.shape != (m,) or order[0] != 0
                or not np.array_equal(np.sort(order), given)):   # cannot happen
            raise RuntimeError(f'visit_order: the route solver returned no valid order '
                               f'({first}): {order}')
        c = path_cost_s(cost_s, order)
        if c < best_cost:
            best, best_cost = order, c
    return best


def apply_visit_order(pattern: Pattern, plant: PlantConfig, cfg: GovernorConfig) -> Pattern:
    """
    Return the pattern in the order the governor plans it (cfg.visit_order).

    'given': the pattern itself. 'optimized': a pattern still in file order (file_index
    0, 1, ...) reordered by optimized_order, its file_index naming each target's index in
    the file; a pattern already reordered is returned as it is, so applying this twice (the
    scenario, then the governor) reorders once. Deterministic: the same file gives the same
    order wherever it is applied (simulate, the governor node, report).
    """
    if cfg.visit_order == 'given' or not pattern.in_file_order:
        return pattern
    cap = cfg.cruise_cap_factor if cfg.speed_search != 'paper' else 0.0
    model = MoveTimeModel.from_plant(plant, cfg.delta_pos_m, cap)
    return pattern.reordered(optimized_order(pattern.targets_m, model))
