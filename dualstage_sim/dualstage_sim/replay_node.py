"""Replay node: plays an MCAP recording back onto its topics with its timing."""

from __future__ import annotations

import argparse
from typing import Sequence

from rclpy.node import Node

from dualstage_common.cli import make_parser, parse_args
from dualstage_common.ros_support import spin_node


def build_parser() -> argparse.ArgumentParser:
    """Return the replay command line."""
    parser = make_parser('replay', __doc__)
    parser.add_argument('mcap', help='MCAP file written by the recorder')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default: 1.0)')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    return parser


class ReplayNode(Node):
    """Skeleton: republishes the recorded messages; the MCAP reader comes later."""

    def __init__(self, options: argparse.Namespace, **kwargs):
        super().__init__('replay', **kwargs)
        self.options = options


def main(args: Sequence[str] | None = None) -> int:
    """Run the replay node; `--help` answers without starting ROS."""
    options, ros_argv = parse_args(build_parser(), args)
    return spin_node(lambda: ReplayNode(options), ros_argv)


if __name__ == '__main__':
    raise SystemExit(main())
