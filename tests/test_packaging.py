"""Every executable of the DESIGN table is found the way `ros2 run PKG EXE` finds it."""

import os
from pathlib import Path
import subprocess

import pytest

ROOT = Path(__file__).resolve().parent.parent

# DESIGN.md, "Executables": (package, executable)
EXECUTABLES = [
    ('dualstage_governor', 'governor'),
    ('dualstage_mpc', 'mpc'),
    ('dualstage_fine', 'fine'),
    ('dualstage_sim', 'sim'),
    ('dualstage_sim', 'simulate'),
    ('dualstage_sim', 'report'),
    ('dualstage_bag', 'recorder'),
    ('dualstage_bag', 'replay'),
    ('dualstage_bag', 'reindex'),
    ('dualstage_bringup', 'bringup'),
    ('dualstage_bringup', 'graph'),
]
PACKAGES = sorted(p.parent.name for p in ROOT.glob('*/package.xml'))


def test_workspace_links_every_package():
    """ros2_ws/src holds a relative link to each top-level package."""
    assert set(PACKAGES) >= {'dualstage_msgs', 'dualstage_common', 'dualstage_governor',
                             'dualstage_mpc', 'dualstage_fine', 'dualstage_sim',
                             'dualstage_bag', 'dualstage_bringup'}
    for pkg in PACKAGES:
        link = ROOT / 'ros2_ws' / 'src' / pkg
        assert link.is_symlink(), f'{link} is not a symlink'
        assert os.readlink(link) == f'../../{pkg}'
        assert link.resolve() == (ROOT / pkg).resolve()


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_is_valid(pkg):
    """package.xml is format 3, validates with catkin_pkg and names its build type."""
    catkin_pkg = pytest.importorskip('catkin_pkg.package')
    package = catkin_pkg.parse_package(ROOT / pkg / 'package.xml')
    package.validate()
    assert package.package_format == 3
    assert package.name == pkg
    build_type = package.get_build_type()
    assert build_type == ('ament_cmake' if pkg == 'dualstage_msgs' else 'ament_python')
    if build_type == 'ament_python':
        assert (ROOT / pkg / 'resource' / pkg).is_file()
        assert (ROOT / pkg / pkg / '__init__.py').is_file()
        cfg = (ROOT / pkg / 'setup.cfg').read_text()
        assert f'script_dir=$base/lib/{pkg}' in cfg.replace(' ', '')
        assert f'install_scripts=$base/lib/{pkg}' in cfg.replace(' ', '')


@pytest.mark.ros
@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_in_ament_index_of_workspace(pkg):
    """The package is registered in the ament index by the ros2_ws install space."""
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    prefix = Path(get_package_prefix(pkg)).resolve()
    assert prefix.is_relative_to((ROOT / 'ros2_ws' / 'install').resolve()), prefix
    assert (Path(get_package_share_directory(pkg)) / 'package.xml').is_file()


@pytest.mark.ros
@pytest.mark.process
@pytest.mark.parametrize('pkg,exe', EXECUTABLES, ids=[f'{p}/{e}' for p, e in EXECUTABLES])
def test_executable_runs_help(pkg, exe):
    """<prefix>/lib/<pkg>/<exe> exists, is executable and answers --help with exit 0."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(pkg)) / 'lib' / pkg / exe
    assert path.is_file(), f'{path} missing'
    assert os.access(path, os.X_OK), f'{path} not executable'
    proc = subprocess.run([str(path), '--help'], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f'usage: {exe}'), proc.stdout


@pytest.mark.ros
@pytest.mark.parametrize('pkg', sorted({p for p, _ in EXECUTABLES}))
def test_no_undocumented_executables(pkg):
    """lib/<pkg> holds exactly the executables of the DESIGN table."""
    from ament_index_python.packages import get_package_prefix
    lib = Path(get_package_prefix(pkg)) / 'lib' / pkg
    assert sorted(p.name for p in lib.iterdir()) == sorted(e for p, e in EXECUTABLES if p == pkg)
