"""Command-line handling shared by the dualstage executables (ROS-free)."""

from __future__ import annotations

import argparse
import json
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
    'ROS arguments go after --ros-args, e.g.\n'
    '  --ros-args --params-file config/default.yaml -p use_sim_time:=true -r __node:=my_name\n'
    'Every node reads the same params YAML (config/default.yaml); without one it uses the\n'
    'defaults of its parameters.')
# Parameters a node cannot start without; its --help names them (make_parser(required=...)).
PATTERN_FILE_HELP = ('pattern_file', 'the pattern CSV (x,y[,dwell_s] in metres), e.g. '
                     '-p pattern_file:=config/patterns/grid.csv')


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


def make_parser(prog: str, description: str | None,
                required: Sequence[tuple[str, str]] = ()) -> argparse.ArgumentParser:
    """
    Return an ArgumentParser whose help also says how to pass ROS arguments.

    required: (ROS argument or parameter, what it is) pairs the node needs, listed in --help
    under "required ROS arguments" (e.g. PATTERN_FILE_HELP).
    """
    summary = (description or '').strip().splitlines()
    epilog = ROS_ARGS_EPILOG
    if required:
        lines = [f'  {name}: {text}' for name, text in required]
        epilog = 'required ROS arguments:\n' + '\n'.join(lines) + '\n\n' + ROS_ARGS_EPILOG
    return argparse.ArgumentParser(
        prog=prog, description=summary[0] if summary else None, epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter)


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


def params_files(ros_args: Sequence[str]) -> list[str]:
    """Return the files of every `--params-file FILE` inside the --ros-args sections."""
    _, ros = split_ros_args(ros_args)
    return [ros[i + 1] for i, arg in enumerate(ros[:-1]) if arg == '--params-file']


def ros_param_arg(name: str, value: str) -> str:
    """
    Return `name:=value` for `--ros-args -p` with value as a YAML string, whatever it holds.

    rcl parses the text after ':=' as YAML, so a path with ' #' (a comment), ': ' (a mapping)
    or one that looks like a number or `true` would not arrive as that string. A JSON string
    literal is a YAML double-quoted scalar: every character arrives unchanged.
    """
    return f'{name}:={json.dumps(str(value), ensure_ascii=False)}'
