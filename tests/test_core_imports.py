"""
Every ROS-free core module imports with rclpy (and every ROS message package) unimportable.

Core modules: every module of the ament_python packages except the ROS adapters, which are
named `*_node.py` (node modules) or `ros_*.py` (other rclpy helpers). They are imported in
a fresh interpreter whose meta path refuses `rclpy`, `rosidl_runtime_py` and any `*_msgs` or
`*_interfaces` package: every attempt to import one raises, whatever was imported before, so
one interpreter for all modules tells each offender as well as one per module did (and
takes 3 s instead of 60). Every module that fails is named with its error.
"""

from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
                   'dualstage_sim', 'dualstage_bag', 'dualstage_bringup')


def is_ros_adapter(path: Path) -> bool:
    """Return True for modules allowed to import rclpy (see the module docstring)."""
    return path.name.endswith('_node.py') or path.name.startswith('ros_')


def core_modules():
    """Return the dotted names of every core module, found by walking the package trees."""
    names = []
    for pkg in PYTHON_PACKAGES:
        base = ROOT / pkg
        for path in sorted((base / pkg).rglob('*.py')):
            if is_ros_adapter(path):
                continue
            parts = list(path.relative_to(base).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            names.append('.'.join(parts))
    return names


BLOCKER = r"""
import importlib, importlib.abc, sys

def blocked(name):
    top = name.partition('.')[0]
    return (top in ('rclpy', 'rosidl_runtime_py') or top.endswith('_msgs')
            or top.endswith('_interfaces'))

class RosBlocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if blocked(name):
            raise ImportError(f'{name} is blocked: core modules must not import ROS')
        return None

sys.meta_path.insert(0, RosBlocker())
modules, roots = sys.argv[1].split(','), sys.argv[2:]
sys.path[:0] = roots
failed = []
for module in modules:
    try:
        importlib.import_module(module)
    except Exception as exc:
        failed.append(f'{module}: {type(exc).__name__}: {exc}')
    leaked = sorted(m for m in sys.modules if blocked(m))
    if leaked:
        failed.append(f'{module}: imported {leaked}')
        break
print('\n'.join(failed), file=sys.stderr)
sys.exit(1 if failed else 0)
"""


def test_discovery_finds_cores():
    """The walk finds each package and skips the node modules."""
    names = core_modules()
    for pkg in PYTHON_PACKAGES:
        assert pkg in names
    assert not [n for n in names if n.endswith('_node')]


def import_without_ros(modules):
    """Import `modules` in a subprocess where ROS cannot be imported; return it."""
    roots = [str(ROOT / pkg) for pkg in PYTHON_PACKAGES]
    return subprocess.run([sys.executable, '-c', BLOCKER, ','.join(modules), *roots],
                          capture_output=True, text=True, timeout=600, cwd=ROOT,
                          stdin=subprocess.DEVNULL)


def test_every_core_module_imports_without_ros():
    """Import every core module in a subprocess where rclpy cannot be imported."""
    proc = import_without_ros(core_modules())
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_the_blocker_names_a_module_that_imports_ros():
    """The check can fail: a node module (it imports rclpy) is named with the reason."""
    proc = import_without_ros(['dualstage_common.params', 'dualstage_bag.recorder_node'])
    assert proc.returncode == 1
    assert 'dualstage_bag.recorder_node: ImportError' in proc.stderr
    assert 'dualstage_common.params' not in proc.stderr
