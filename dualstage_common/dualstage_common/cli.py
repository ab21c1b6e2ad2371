"""Command-line handling shared by the dualstage executables (ROS-free)."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

# Environment of the node processes (read by dualstage_common.ros_support; bringup sets them):
# the rclpy executor a node spins in, 'single' (SingleThreadedExecutor, the default) or
# 'events' (rclpy.experimental.EventsExecutor) ...
EXECUTOR_ENV = 'DUALSTAGE_EXECUTOR'
# ... and a folder: if set, each node runs its spin loop under cProfile and writes
# <folder>/<node name>.prof at exit (a profiling aid).
PROFILE_ENV = 'DUALSTAGE_PROFILE_DIR'

ROS_ARGS_EPILOG = (
    'ROS arguments go after --ros-args, e.g. '
    '--ros-args --params-file config/default.yaml -p use_sim_time:=true -r __node:=my_name')


def split_ros_args(args: Sequence[str]) -> tuple[list[str], list[str]]:
    """
    Split command-line arguments into the program's own and the ROS ones.

    ROS arguments are every `--ros-args ... [--]` section, markers included, as rcl expects them.
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in args:
        if arg == '--ros-args':
            in_ros = True
            ros.append(arg)
        elif in_ros and arg == '--':
            in_ros = False
            ros.append(arg)
        elif in_ros:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def make_parser(prog: str, description: str | None) -> argparse.ArgumentParser:
    """Return an ArgumentParser whose help also says how to pass ROS arguments."""
    summary = (description or '').strip().splitlines()
    return argparse.ArgumentParser(
        prog=prog, description=summary[0] if summary else None, epilog=ROS_ARGS_EPILOG)


def parse_args(parser: argparse.ArgumentParser,
               args: Sequence[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    """
    Parse the program's own arguments; return them and the argv to hand to rclpy.init.

    `args` excludes the program name (default: sys.argv[1:]). `--help` prints and exits 0
    here, before any ROS initialisation.
    """
    argv = list(sys.argv[1:] if args is None else args)
    own, ros = split_ros_args(argv)
    namespace = parser.parse_args(own)
    return namespace, [parser.prog] + ros
