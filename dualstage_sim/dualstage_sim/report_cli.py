"""`report`: metrics JSON and PNG plots (Figs. 7-11 of the paper) from a run's output."""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Sequence

EXIT_OK = 0
EXIT_USAGE = 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='report', description='Compute the metrics and draw the plots of a run from '
        'the output folder of `simulate` (trajectory.npz).')
    p.add_argument('run', help='output folder of simulate (or its trajectory.npz)')
    p.add_argument('--out', default=None,
                   help='folder for metrics.json and the PNGs (default: the run folder)')
    return p


def report_main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with argv (sys.argv[1:] if None); return the exit status."""
    args = _parser().parse_args(argv)
    run_path = Path(args.run)
    if run_path.suffix == '.mcap':
        print('report: MCAP input is not supported yet; pass the simulate output folder',
              file=sys.stderr)
        return EXIT_USAGE
    from dualstage_sim.closed_loop import load_trajectory, METRICS_FILE, metrics_json
    from dualstage_sim.metrics import compute_metrics, fine_plant_peak_ratios
    from dualstage_sim.report_plots import write_plots
    try:
        traj = load_trajectory(run_path)
    except (OSError, ValueError, KeyError) as exc:
        print(f'report: cannot read a trajectory from {run_path}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.out) if args.out else (run_path if run_path.is_dir() else run_path.parent)
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(traj)
    (out / METRICS_FILE).write_text(metrics_json(metrics) + '\n')
    for f in write_plots(traj, out):
        print(f'report: wrote {f}', file=sys.stderr)
    speed, accel = fine_plant_peak_ratios(traj)
    print(f'report: fine stage plant peaks (inside ticks, ZOH of the command included): '
          f'speed {speed:.3f} of v_max,f, acceleration {accel:.3f} of a_max,f',
          file=sys.stderr)
    print(metrics_json(metrics))
    return EXIT_OK


def main(args: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(report_main(args))


if __name__ == '__main__':
    main()
