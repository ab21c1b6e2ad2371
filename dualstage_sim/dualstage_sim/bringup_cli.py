"""Bringup: start the graph (sim, governor, mpc, fine, recorder) as processes and summarise."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from dualstage_common.cli import make_parser, parse_args

# (package, executable) started by bringup, in start order: the recorder first so that it
# sees every message, the sim last since it owns /clock and starts the run.
GRAPH = (
    ('dualstage_sim', 'recorder'),
    ('dualstage_governor', 'governor'),
    ('dualstage_mpc', 'mpc'),
    ('dualstage_fine', 'fine'),
    ('dualstage_sim', 'sim'),
)


def build_parser() -> argparse.ArgumentParser:
    """Return the bringup command line."""
    parser = make_parser('bringup', __doc__)
    parser.add_argument('--params', default='config/default.yaml',
                        help='ROS 2 params YAML for every node (default: %(default)s)')
    parser.add_argument('--pattern', default=None,
                        help='target pattern CSV (default: the one named in --params)')
    parser.add_argument('--out', default='out',
                        help='folder for the MCAP file and the summary (default: %(default)s)')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='sim time mode (default: %(default)s)')
    return parser


def main(args: Sequence[str] | None = None) -> int:
    """Parse the command line; the process launcher comes with a later issue."""
    parse_args(build_parser(), args)
    print('bringup: not implemented yet (skeleton)', file=sys.stderr)
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
