"""`simulate`: run a scenario's closed loop without ROS, print the metrics JSON, save the run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Sequence

from dualstage_common.params import ParamError
from dualstage_common.pattern import PatternError
from dualstage_sim.metrics import RATIO_KEYS

EXIT_OK = 0
EXIT_LIMITS = 1      # the run ended unfinished, missed a target or violated a limit
EXIT_USAGE = 2       # bad arguments, parameters or pattern


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='simulate', description='Run the dual-stage closed loop (governor -> MPC -> '
        'fine PID -> plants) in one process without ROS; print the metrics JSON and save '
        'metrics.json and trajectory.npz into --out.')
    p.add_argument('--params', default='config/default.yaml',
                   help='ROS 2 params YAML holding every parameter (default: %(default)s)')
    p.add_argument('--pattern', default='config/patterns/grid.csv',
                   help='pattern CSV x,y[,dwell_s] in metres (default: %(default)s)')
    p.add_argument('--out', default='out/run',
                   help='output folder, created if missing (default: %(default)s)')
    group = p.add_mutually_exclusive_group()
    group.add_argument('--progress', dest='progress', action='store_true', default=None,
                       help='always print progress lines on stderr')
    group.add_argument('--no-progress', dest='progress', action='store_false',
                       help='never print progress lines')
    return p


def limits_met(metrics: dict) -> bool:
    """Return True if every ratio is <= 1 and every target was reached."""
    return (all(metrics[k] is not None and metrics[k] <= 1.0 for k in RATIO_KEYS)
            and metrics['points_reached'] == metrics['points_total']
            and metrics['inspection_time_s'] is not None)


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
    result = run(scenario, pattern, progress=args.progress, reference=governor)
    out = result.save(args.out)
    (Path(out) / 'params.json').write_text(json.dumps(
        {'params_file': str(args.params), 'pattern_file': str(args.pattern),
         'parameters': scenario.to_params()}, indent=2) + '\n')
    print(metrics_json(result.metrics))
    if not result.finished:
        print('simulate: the run did not finish'
              + (' (governor STALLED)' if result.stalled else ' (sim.max_run_time_s)'),
              file=sys.stderr)
    ok = result.finished and limits_met(result.metrics)
    return EXIT_OK if ok else EXIT_LIMITS


def main(args: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    sys.exit(simulate_main(args))


if __name__ == '__main__':
    main()
