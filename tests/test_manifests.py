"""
Every package.xml declares what its sources import; no control package imports another.

The imports are read from the sources (ast), not guessed: every top-level module that is not
in the standard library maps to a dependency key (ROS and sibling packages by their own name,
third-party modules by their rosdep key; pip-only ones by their `-pip` key). An import guarded
by `except ImportError` is optional and may stay undeclared.
"""

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ElementTree

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = sorted(p.parent.name for p in ROOT.glob('dualstage_*/setup.py'))
CONTROL_PACKAGES = ('dualstage_governor', 'dualstage_mpc', 'dualstage_fine')

# module -> dependency key (rosdep's names; `-pip` keys are pip packages)
THIRD_PARTY_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'osqp': 'python3-osqp-pip',
    'mcap': 'python3-mcap-pip',
    'mcap_ros2': 'python3-mcap-ros2-support-pip',
}
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs', 'rosgraph_msgs',
                'ament_index_python'}


def _guarded(node: ast.AST, parents: dict) -> bool:
    """Return True if node sits in a `try:` body whose handlers catch ImportError."""
    while node in parents:
        child, node = node, parents[node]
        if isinstance(node, ast.Try) and child in node.body:
            for handler in node.handlers:
                names = handler.type
                caught = names.elts if isinstance(names, ast.Tuple) else [names]
                if any(isinstance(n, ast.Name) and n.id in ('ImportError',
                                                            'ModuleNotFoundError')
                       for n in caught):
                    return True
    return False


def imported_modules(package: str) -> dict[str, set[str]]:
    """Return {top-level module: {files}} of the required imports in package's sources."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / package / package).rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
        parents = {child: parent for parent in ast.walk(tree)
                   for child in ast.iter_child_nodes(parent)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            if _guarded(node, parents):
                continue
            for name in names:
                top = name.split('.')[0]
                if top in sys.stdlib_module_names or top in ('__future__', package):
                    continue
                found.setdefault(top, set()).add(path.name)
    return found


def declared_dependencies(package: str) -> set[str]:
    """Return the names of every *depend element of package.xml."""
    root = ElementTree.parse(ROOT / package / 'package.xml').getroot()
    return {el.text.strip() for el in root if el.tag.endswith('depend') and el.text}


def dependency_key(module: str) -> str:
    """Return the package.xml key of a top-level module (fails for an unknown module)."""
    if module.startswith('dualstage_') or module in ROS_PACKAGES:
        return module
    assert module in THIRD_PARTY_KEYS, (
        f'no dependency key known for the module {module!r}: add it to THIRD_PARTY_KEYS '
        '(its rosdep key, or python3-<name>-pip for a pip-only package)')
    return THIRD_PARTY_KEYS[module]


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_package_xml_declares_every_import(package):
    declared = declared_dependencies(package)
    missing = {dependency_key(m): sorted(files)
               for m, files in imported_modules(package).items()
               if dependency_key(m) not in declared}
    assert not missing, f'{package}/package.xml does not declare {missing} (key: files)'


@pytest.mark.parametrize('package', CONTROL_PACKAGES)
def test_no_control_package_imports_another(package):
    others = set(CONTROL_PACKAGES) - {package}
    crossing = {m: sorted(f) for m, f in imported_modules(package).items() if m in others}
    assert not crossing, f'{package} imports {crossing}: shared code belongs in dualstage_common'


def test_bag_package_depends_on_no_control_package():
    imports = set(imported_modules('dualstage_bag')) | declared_dependencies('dualstage_bag')
    assert not imports & {*CONTROL_PACKAGES, 'dualstage_sim', 'dualstage_bringup'}


def test_the_import_scan_sees_guarded_and_required_imports(tmp_path, monkeypatch):
    """The scanner itself: a required import is found, an ImportError-guarded one is not."""
    package = tmp_path / 'dualstage_probe' / 'dualstage_probe'
    package.mkdir(parents=True)
    (package / 'a.py').write_text(
        'import numpy\nfrom mcap.reader import make_reader\nimport os\n'
        'try:\n    import matplotlib\nexcept ImportError:\n    matplotlib = None\n')
    monkeypatch.setattr(sys.modules[__name__], 'ROOT', tmp_path)
    assert set(imported_modules('dualstage_probe')) == {'numpy', 'mcap'}
