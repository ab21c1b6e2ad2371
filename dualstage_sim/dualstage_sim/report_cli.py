"""`report`: metrics JSON and PNG plots (Figs. 7-11 of the paper) from a run's output."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
import sys
from typing import Sequence, TYPE_CHECKING

if TYPE_CHECKING:
    from dualstage_sim.arrivals import TargetArrival
    from dualstage_sim.trajectory import Trajectory

from dualstage_common.output_files import check_output_dir, OutputError, OutputFiles

EXIT_OK = 0
EXIT_USAGE = 2    # bad arguments, an unreadable run, or --out not writable
EXIT_OUTPUT = 3   # the metrics were printed, but a file of --out was not written


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='report', description='Compute the metrics and draw the plots of a run from '
        'the output folder of `simulate` (trajectory.npz) or from a recording (MCAP); '
        'metrics.json and the PNGs are written all or none. Exit status: 0 written, 2 bad '
        'input or --out not writable (checked before reading the run), 3 a file not written.')
    p.add_argument('run', help='output folder of simulate (or its trajectory.npz), or a '
                   'recording: a bag folder or its .mcap file')
    p.add_argument('--params', default=None,
                   help='params YAML of a recording (default: the copy the recorder stored '
                   'in the MCAP as attachment params.yaml)')
    p.add_argument('--pattern', default=None,
                   help='pattern CSV of a recording (default: the attachment pattern.csv)')
    p.add_argument('--out', default=None,
                   help='folder for metrics.json and the PNGs (default: the run folder)')
    p.add_argument('--no-plots', action='store_true',
                   help='write metrics.json only (no PNG; matplotlib is not imported)')
    return p


def is_recording(path: Path) -> bool:
    """Return True for an .mcap file or a folder holding one (a rosbag2 bag)."""
    return path.suffix == '.mcap' or (path.is_dir() and any(path.glob('*.mcap')))


def trajectory_from_recording(
        path: Path, params: str | None,
        pattern: str | None) -> tuple[Trajectory, int, list[TargetArrival] | None]:
    """
    Return (Trajectory, deadline misses, arrivals published) of a recording.

    The scenario comes from --params/--pattern, else from the attachments params.yaml and
    pattern.csv that the recorder stores in the MCAP. The arrivals are None for a recording
    without /dualstage/arrivals (made before the topic existed).
    """
    import tempfile

    from dualstage_bag.bag_reader import attachments, decode
    from dualstage_sim.recording import arrivals_from_messages, deadline_misses
    from dualstage_sim.recording import trajectory_from_messages
    from dualstage_sim.scenario import Scenario
    stored = attachments(path)
    with tempfile.TemporaryDirectory() as tmp:
        if params is None:
            if 'params.yaml' not in stored:
                raise ValueError('no --params given and no params.yaml attachment in the MCAP')
            params = str(Path(tmp) / 'params.yaml')
            Path(params).write_bytes(stored['params.yaml'])
        if pattern is None:
            if 'pattern.csv' not in stored:
                raise ValueError('no --pattern given and no pattern.csv attachment in the MCAP')
            pattern = str(Path(tmp) / 'pattern.csv')
            Path(pattern).write_bytes(stored['pattern.csv'])
        scenario = Scenario.from_yaml(params)
        pat = scenario.load_pattern(pattern)
    from dualstage_sim.metrics import plant_peaks_inside_ticks
    messages = [(m.topic, m.message) for m in decode(path)]
    traj = trajectory_from_messages(scenario, pat, messages)
    # the states are sampled at the ticks: the limits are judged inside them, on the plants
    traj = dataclasses.replace(
        traj, **plant_peaks_inside_ticks(scenario.plant, traj, scenario.sim.substeps))
    return traj, deadline_misses(messages), arrivals_from_messages(messages)


def arrival_lines(traj: Trajectory, recorded: list[TargetArrival] | None) -> list[str]:
    """
    Return the report's lines on arrivals: disagreements (warnings), then missed targets.

    recorded: the arrivals the sim published (None: not recorded; the trajectory's own
    arrivals are reported). Targets are named by their pattern file row.
    """
    from dualstage_sim.arrivals import arrival_disagreements, arrivals_of_trajectory
    from dualstage_sim.arrivals import missed_targets
    computed = arrivals_of_trajectory(traj) if traj.ticks else []
    lines = []
    if recorded is not None:
        lines += [f'warning: the recorded arrivals differ from the trajectory\'s: {d}'
                  for d in arrival_disagreements(recorded, computed)]
    source = 'recorded' if recorded is not None else 'from the trajectory'
    missed = missed_targets(recorded if recorded is not None else computed,
                            [int(i) for i in traj.visit_order])
    lines += [f'target missed ({source} arrivals, index in the pattern file): {m}'
              for m in missed]
    return lines


def report_main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with argv (sys.argv[1:] if None); return the exit status."""
    args = _parser().parse_args(argv)
    run_path = Path(args.run)
    from dualstage_sim.closed_loop import load_trajectory, METRICS_FILE, metrics_json
    from dualstage_sim.metrics import compute_metrics, fine_plant_peak_ratios, visit_lines
    if not run_path.exists():
        print(f'report: cannot read a trajectory from {run_path}: no such file or folder',
              file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.out) if args.out else (run_path if run_path.is_dir() else run_path.parent)
    try:
        check_output_dir(out)
    except OutputError as exc:
        print(f'report: --out: {exc}', file=sys.stderr)
        return EXIT_USAGE
    try:
        if is_recording(run_path):
            traj, misses, recorded = trajectory_from_recording(run_path, args.params,
                                                               args.pattern)
        else:
            traj, misses, recorded = load_trajectory(run_path), None, None
    except (OSError, ValueError, KeyError) as exc:
        print(f'report: cannot read a trajectory from {run_path}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    metrics = compute_metrics(traj)
    if misses is not None:
        metrics['deadline_misses'] = misses
    if recorded is not None:     # what the camera was told: the arrivals the sim published
        metrics['points_reached'] = sum(a.reached for a in recorded)
    output_error = None
    try:
        with OutputFiles(out) as files:
            files.write_text(METRICS_FILE, metrics_json(metrics) + '\n')
            if not args.no_plots:
                from dualstage_sim.report_plots import plot_writers
                for name, draw in plot_writers(traj):
                    files.write(name, draw)
        for f in files.written:
            print(f'report: wrote {f}', file=sys.stderr)
        for line in visit_lines(traj):
            if not line.startswith('targets not reached'):   # arrival_lines name them
                print(f'report: {line}', file=sys.stderr)
    except OutputError as exc:
        output_error = exc
    for line in arrival_lines(traj, recorded):
        print(f'report: {line}', file=sys.stderr)
    speed, accel = fine_plant_peak_ratios(traj)
    print(f'report: fine stage plant peaks (inside ticks, ZOH of the command included): '
          f'speed {speed:.3f} of v_max,f, acceleration {accel:.3f} of a_max,f',
          file=sys.stderr)
    try:
        print(metrics_json(metrics), flush=True)
    except OSError as exc:
        print(f'report: cannot write the metrics to stdout: {exc}', file=sys.stderr)
        return EXIT_OUTPUT
    if output_error is not None:
        print(f'report: {output_error}; nothing was written to {out} (the metrics are on '
              f'stdout)', file=sys.stderr)
        return EXIT_OUTPUT
    return EXIT_OK


def main(args: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(report_main(args))


if __name__ == '__main__':
    main()
