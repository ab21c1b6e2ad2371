"""
Every ROS-free core module imports with rclpy (and every ROS message package) unimportable.

Core modules: every module of the ament_python packages except the ROS adapters, which are
named `*_node.py` (node modules) or `ros_*.py` (other rclpy helpers). Each is imported in a
fresh interpreter whose meta path refuses `rclpy`, `rosidl_runtime_py` and any `*_msgs` or
`*_interfaces` package.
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
sys.path[:0] = sys.argv[2:]
importlib.import_module(sys.argv[1])
leaked = sorted(m for m in sys.modules if blocked(m))
assert not leaked, leaked
"""


def test_discovery_finds_cores():
    """The walk finds each package and skips the node modules."""
    names = core_modules()
    for pkg in PYTHON_PACKAGES:
        assert pkg in names
    assert not [n for n in names if n.endswith('_node')]


@pytest.mark.parametrize('module', core_modules())
def test_core_module_imports_without_ros(module):
    """Import one core module in a subprocess where rclpy cannot be imported."""
    roots = [str(ROOT / pkg) for pkg in PYTHON_PACKAGES]
    proc = subprocess.run([sys.executable, '-c', BLOCKER, module, *roots],
                          capture_output=True, text=True, timeout=120, cwd=ROOT,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-3000:]
