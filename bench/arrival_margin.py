#!/usr/bin/env python3
"""
Arrival margin (issue 16.4): how far each run is from the fine loop's clip, at every arrival.

For each config pattern the offline closed loop runs with config/default.yaml, and the fine
target r = ref - y_s of every tick (y_s the plant's) goes through
dualstage_fine.deadbeat_bound with the plant's own fine velocity: the tick's peak |y_f''|
bound under the unclipped one-step command over a_max,f (a ratio above 1 is a tick whose
command safe_command would move: the clip). Per pattern: inspection time, ticks over 1 (the
clip's demand), ticks whose applied command is not the one-step inverse (the clip, or an
arrival plan of dualstage_fine.arrival_plan), the largest ratio over the run and over the
last tick before each arrival (the tick whose command places the beam on its target; the
plans change what it starts from, so the ratio is the demand of the recorded target sequence
from the plant on it, not of the planned state), the largest |beam error| at an arrival, and
the two parts of the fine target's speed at those ticks: ref's own and the coarse stage's.
Optionally the same with the governor's hold cap on ref's speed off (Governor.hold_cap_mps
replaced by no cap, for this measurement only: the lookahead search of the defaults applies
it always). Usage: python3 bench/arrival_margin.py [--no-hold-cap] [pattern...]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import bench_paths  # noqa: F401 - puts the sources on sys.path

from dualstage_fine.deadbeat_bound import DeadbeatBound  # noqa: E402
from dualstage_fine.zoh_inverse import ZohInverse  # noqa: E402
from dualstage_governor.governor import Governor  # noqa: E402
from dualstage_sim.arrivals import arrivals_of_trajectory  # noqa: E402
from dualstage_sim.closed_loop import run  # noqa: E402
from dualstage_sim.scenario import Scenario  # noqa: E402

ROOT = bench_paths.ROOT
PATTERNS = ('grid', 'irregular', 'random', 'dense_grid', 'sparse_jumps')


def margins(scenario: Scenario, result) -> dict:
    """Return the clip ratios of a run (module docstring)."""
    traj = result.trajectory
    tf = scenario.plant.timing.tf_s
    ratio = np.zeros((len(traj.t_s) - 1, 2))
    off_track = np.zeros((len(traj.t_s) - 1, 2), dtype=bool)
    for ax in range(2):
        inverse = ZohInverse(scenario.plant.fine[ax], tf)
        bound = DeadbeatBound(inverse)
        a_max = scenario.plant.fine[ax].a_max_mps2
        r = traj.ref_pos_m[:, ax] - traj.coarse_pos_m[:, ax]
        s = np.diff(r) / tf
        for i in range(len(s)):
            ratio[i, ax] = bound.tick(s[i], traj.fine_vel_mps[i, ax]).peak_bound_mps2 / a_max
            wanted = inverse.command_to(r[i + 1], traj.fine_pos_m[i, ax],
                                        traj.fine_vel_mps[i, ax])
            off_track[i, ax] = abs(traj.fine_cmd_m[i, ax] - wanted) > 1e-9 * (1 + abs(wanted))
    arrivals = arrivals_of_trajectory(traj)
    before = [a.tick - 1 for a in arrivals if a.tick >= 1]
    ref_s = np.abs(np.diff(traj.ref_pos_m, axis=0)) / tf
    ys_s = np.abs(np.diff(traj.coarse_pos_m, axis=0)) / tf
    return {
        'time_s': float(result.metrics['inspection_time_s']),
        'reached': f'{sum(a.reached for a in arrivals)}/{len(traj.targets_m)}',
        'clip_ticks': int(np.sum(ratio > 1.0)),
        'off_track_ticks': int(np.sum(off_track.any(axis=1))),
        'max_ratio': float(ratio.max()),
        'max_ratio_arrival': float(ratio[before].max()) if before else 0.0,
        'max_beam_err_um': 1e6 * max((float(np.hypot(*a.beam_error_m)) for a in arrivals),
                                     default=0.0),
        'ref_speed_arrival': float(ref_s[before].max()) if before else 0.0,
        'ys_speed_arrival': float(ys_s[before].max()) if before else 0.0,
    }


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--no-hold-cap', action='store_true', help='no hold cap on ref speed')
    ap.add_argument('patterns', nargs='*', default=list(PATTERNS))
    args = ap.parse_args(argv)
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    if args.no_hold_cap:
        Governor.hold_cap_mps = lambda self: np.full(2, np.inf)
    print('| pattern | time [s] | reached | clip ticks | ticks off the inverse | max ratio | '
          'max ratio, tick before arrival | max beam error at arrival [um] | '
          'max ref speed there [m/s] | max y_s speed there [m/s] |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name in args.patterns:
        pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / f'{name}.csv')
        m = margins(scenario, run(scenario, pattern, progress=False))
        print(f"| {name} | {m['time_s']:.3f} | {m['reached']} | {m['clip_ticks']} | "
              f"{m['off_track_ticks']} | {m['max_ratio']:.3f} | {m['max_ratio_arrival']:.3f} | "
              f"{m['max_beam_err_um']:.3g} | {m['ref_speed_arrival']:.3f} | "
              f"{m['ys_speed_arrival']:.3f} |", flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
