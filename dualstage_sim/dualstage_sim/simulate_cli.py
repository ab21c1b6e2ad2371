"""`simulate`: run a scenario's closed loop without ROS, print the metrics JSON, save the run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Sequence

from dualstage_common.output_files import check_output_dir, OutputError, OutputFiles
from dualstage_common.params import ParamError
from dualstage_common.pattern import PatternError
from dualstage_sim.verdict import run_problems, verdict_line

EXIT_OK = 0
EXIT_LIMITS = 1      # the run ended unfinished, missed a target or violated a limit
EXIT_USAGE = 2       # bad arguments, parameters or pattern, or --out not writable
EXIT_OUTPUT = 3      # the run's metrics were printed, but a file of --out was not written
PARAMS_RECORD_FILE = 'params.json'


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='simulate', description='Run the dual-stage closed loop (governor -> MPC -> '
        'fine PID -> plants) in one process without ROS; print the metrics JSON and save '
        'metrics.json, trajectory.npz and params.json into --out (all or none). Exit status: 0 '
        'limits met, 1 a limit broken, a target missed or the run unfinished, 2 bad input or '
        '--out not writable (checked before the run), 3 a file of --out not written.')
    p.add_argument('--params', default='config/default.yaml',
                   help='ROS 2 params YAML holding every parameter (default: %(default)s)')
    p.add_argument('--pattern', default='config/patterns/grid.csv',
                   help='pattern CSV x,y[,dwell_s] in metres (default: %(default)s)')
    p.add_argument('--out', default='out/run',
                   help='output folder, created if missing and checked writable before the run '
                   '(default: %(default)s)')
    group = p.add_mutually_exclusive_group()
    group.add_argument('--progress', dest='progress', action='store_true', default=None,
                       help='always print progress lines on stderr')
    group.add_argument('--no-progress', dest='progress', action='store_false',
                       help='never print progress lines')
    return p


def simulate_main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with argv (sys.argv[1:] if None); return the exit status."""
    args = _parser().parse_args(argv)
    from dualstage_sim.closed_loop import default_governor, metrics_json, run
    from dualstage_sim.scenario import Scenario
    try:
        scenario = Scenario.from_yaml(args.params)
        pattern = scenario.load_pattern(args.pattern)
        # the governor's coupled checks (terminal box, first target) refuse before any run
        governor = default_governor(scenario, pattern)
    except (ParamError, PatternError) as exc:
        print(f'simulate: {exc}', file=sys.stderr)
        return EXIT_USAGE
    try:
        out = check_output_dir(args.out)
    except OutputError as exc:
        print(f'simulate: --out: {exc}', file=sys.stderr)
        return EXIT_USAGE
    result = run(scenario, pattern, progress=args.progress, reference=governor)
    output_error = None
    try:
        write_outputs(out, result, {
            'params_file': str(args.params), 'pattern_file': str(args.pattern),
            'parameters': scenario.to_params(),
            'visit_order': [int(i) for i in result.trajectory.visit_order]})
    except OutputError as exc:
        output_error = exc
    try:
        print(metrics_json(result.metrics), flush=True)
    except OSError as exc:
        print(f'simulate: cannot write the metrics to stdout: {exc}', file=sys.stderr)
        return EXIT_OUTPUT
    if result.unfinished:
        print(f'simulate: {result.unfinished}', file=sys.stderr)
    if output_error is not None:
        print(f'simulate: {output_error}; nothing of this run was saved in {out} '
              f'(its metrics are on stdout)', file=sys.stderr)
        return EXIT_OUTPUT
    problems = run_problems(result.metrics)
    if problems:   # the same judgement as bringup's (dualstage_sim.verdict)
        print(f'simulate: FAILED: {verdict_line(problems)}', file=sys.stderr)
        from dualstage_sim.arrivals import arrivals_of_trajectory, missed_targets
        for line in missed_targets(arrivals_of_trajectory(result.trajectory),
                                   result.trajectory.visit_order, pattern.row_name,
                                   scenario.sim.target_tol_m):
            print(f'simulate: {args.pattern}: {line}', file=sys.stderr)
    return EXIT_OK if result.finished and not problems else EXIT_LIMITS


def write_outputs(out: Path, result, params_record: dict) -> list[Path]:
    """
    Write trajectory.npz, metrics.json and params.json into `out`, all or none.

    Raises OutputError naming the file that could not be written; `out` then holds what it
    held before (output_files.OutputFiles).
    """
    from dualstage_sim.closed_loop import METRICS_FILE, metrics_json, TRAJECTORY_FILE
    with OutputFiles(out) as files:
        files.write(TRAJECTORY_FILE, result.trajectory.save)
        files.write_text(METRICS_FILE, metrics_json(result.metrics) + '\n')
        files.write_text(PARAMS_RECORD_FILE, json.dumps(params_record, indent=2) + '\n')
    return files.written


def main(args: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(simulate_main(args))


if __name__ == '__main__':
    main()
