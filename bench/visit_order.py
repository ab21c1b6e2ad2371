#!/usr/bin/env python3
"""
Route libraries for governor.visit_order: optimized (issue 13, item 4), by measurement.

For the shipped patterns (config/patterns/*.csv) and seeded random ones (uniform in the
+-0.1 m square and clustered, 40-150 points), each candidate orders the targets as an open
path from the first target under dualstage_governor.visit_order.MoveTimeModel (the
default machine); the table gives the path cost (model move time, s, lower is better) and
the solve time (wall, s), and whether two calls gave the same order (determinism).

Candidates (each only if installed; the project pins only the chosen one):
- ortools: what dualstage_governor.visit_order uses: OR-Tools routing, the cheapest of five
  first solutions (visit_order.FIRST_SOLUTIONS) each improved by greedy descent to a local
  minimum (no time limit: deterministic);
- ortools-pca: PATH_CHEAPEST_ARC alone + greedy descent;
- ortools-gls: the same with guided local search for 1 s (wall-clock bounded);
- elkai: LKH-3 (elkai.DistanceMatrix.solve_tsp, 10 runs), the open path by a dummy node
  (0 to the start, a large cost to every other target, 0 from every target's side);
- fast-tsp: fast_tsp.find_tour (1 thread, stop on convergence), the same dummy node; its
  costs are uint16, so the model's times are scaled to fit (n-1) x max + the dummy's cost;
- nearest: nearest neighbour from the start (no library), a reference.

Usage: python3 bench/visit_order.py
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

import bench_paths  # noqa: F401 - puts the sources on sys.path

from bench_paths import DEFAULT_PARAMS, PATTERN_DIR  # noqa: E402
from dualstage_governor.visit_order import _solve_open_path, MoveTimeModel  # noqa: E402
from dualstage_governor.visit_order import order_for_costs, path_cost_s  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402

SHIPPED = ('grid', 'dense_grid', 'random', 'sparse_jumps', 'irregular')
RANDOM_SIZES = (40, 80, 150)


def _dummy_matrix(cost: np.ndarray, unit_s: float, big: int) -> list[list[int]]:
    """Return the symmetric (M+1) integer matrix whose best cycle is the best open path."""
    m = cost.shape[0]
    out = np.zeros((m + 1, m + 1), dtype=np.int64)
    out[:m, :m] = np.rint(cost / unit_s)
    out[m, 1:m] = big
    out[1:m, m] = big
    return out.tolist()


def _cycle_to_path(tour: list[int], m: int) -> np.ndarray:
    """Rotate a cycle over M+1 nodes (dummy M) into the open path from node 0."""
    t = list(tour)
    if len(t) == m + 2 and t[0] == t[-1]:
        t = t[:-1]
    k = t.index(m)
    t = t[k + 1:] + t[:k]
    if t[0] != 0:
        t = t[::-1]
    return np.array(t, dtype=int)


def solve_ortools(cost: np.ndarray) -> np.ndarray:
    """Return the order dualstage_governor.visit_order chooses."""
    return order_for_costs(cost)


def solve_ortools_pca(cost: np.ndarray) -> np.ndarray:
    """Return OR-Tools' PATH_CHEAPEST_ARC + greedy descent order."""
    return _solve_open_path(cost, 'PATH_CHEAPEST_ARC')


def solve_ortools_gls(cost: np.ndarray) -> np.ndarray:
    """Return OR-Tools' order after 1 s of guided local search."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    m = cost.shape[0]
    arcs = np.rint(cost / 1e-6).astype(np.int64)
    manager = pywrapcp.RoutingIndexManager(m + 1, 1, [0], [m])
    routing = pywrapcp.RoutingModel(manager)

    def arc(i: int, j: int) -> int:
        a, b = manager.IndexToNode(i), manager.IndexToNode(j)
        return 0 if m in (a, b) else int(arcs[a, b])

    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitCallback(arc))
    p = pywrapcp.DefaultRoutingSearchParameters()
    p.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    p.local_search_metaheuristic = \
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    p.time_limit.FromMilliseconds(1000)
    sol = routing.SolveWithParameters(p)
    order, idx = [], routing.Start(0)
    while not routing.IsEnd(idx):
        order.append(manager.IndexToNode(idx))
        idx = sol.Value(routing.NextVar(idx))
    return np.array(order)


def solve_elkai(cost: np.ndarray) -> np.ndarray:
    """Return LKH-3's order (elkai), the open path by a dummy node."""
    import elkai
    m = cost.shape[0]
    unit = 1e-4                       # LKH multiplies weights internally: keep them small
    big = int(math.ceil((m - 1) * cost.max() / unit)) + 1
    tour = elkai.DistanceMatrix(_dummy_matrix(cost, unit, big)).solve_tsp(runs=10)
    return _cycle_to_path(tour, m)


def solve_fast_tsp(cost: np.ndarray) -> np.ndarray:
    """Return fast-tsp's order, the open path by a dummy node."""
    import fast_tsp
    m = cost.shape[0]
    big = 65535
    unit = (m - 1) * cost.max() / (big - 1)        # (n-1) x max edge below the dummy's cost
    tour = fast_tsp.find_tour(_dummy_matrix(cost, unit, big), duration_seconds=math.inf,
                              max_threads=1, stop_when_converged=True)
    return _cycle_to_path(tour, m)


def solve_nearest(cost: np.ndarray) -> np.ndarray:
    """Return the nearest-neighbour order from target 0."""
    m = cost.shape[0]
    left, order = set(range(1, m)), [0]
    while left:
        nxt = min(left, key=lambda j: (cost[order[-1], j], j))
        order.append(nxt)
        left.remove(nxt)
    return np.array(order)


SOLVERS = {'ortools': solve_ortools, 'ortools-pca': solve_ortools_pca,
           'ortools-gls': solve_ortools_gls, 'elkai': solve_elkai, 'fast-tsp': solve_fast_tsp,
           'nearest': solve_nearest}


def patterns(scenario: Scenario) -> list[tuple[str, np.ndarray]]:
    """Return (name, targets) of the shipped and the seeded random patterns."""
    out = [(name, scenario.load_pattern(PATTERN_DIR / f'{name}.csv').targets_m)
           for name in SHIPPED]
    rng = np.random.default_rng(13)
    for n in RANDOM_SIZES:
        out.append((f'uniform {n}', rng.uniform(-0.1, 0.1, (n, 2))))
    for n in RANDOM_SIZES:
        centres = rng.uniform(-0.1, 0.1, (max(2, n // 10), 2))
        pts = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.004, (n, 2))
        out.append((f'clustered {n}', np.clip(pts, -0.2, 0.2)))
    return out


def main() -> int:
    """Print one row per pattern and solver."""
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    g = scenario.governor
    model = MoveTimeModel.from_plant(scenario.plant, g.delta_pos_m, g.cruise_cap_factor)
    print('| pattern | M | given [s] | ' + ' | '.join(
        f'{s} [s] (solve s)' for s in SOLVERS) + ' |')
    print('|---|---|---|' + '---|' * len(SOLVERS))
    for name, targets in patterns(scenario):
        cost = model.matrix_s(targets)
        given = path_cost_s(cost, np.arange(len(targets)))
        cells = []
        for sname, solve in SOLVERS.items():
            try:
                t0 = time.perf_counter()
                order = solve(cost)
                dt = time.perf_counter() - t0
            except ImportError:
                cells.append('not installed')
                continue
            assert order[0] == 0 and np.array_equal(np.sort(order), np.arange(len(targets)))
            same = np.array_equal(order, solve(cost)) if sname != 'nearest' else True
            cells.append(f'{path_cost_s(cost, order):.3f} ({dt:.2f})'
                         + ('' if same else ' nondet.'))
        print(f'| {name} | {len(targets)} | {given:.3f} | ' + ' | '.join(cells) + ' |',
              flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
