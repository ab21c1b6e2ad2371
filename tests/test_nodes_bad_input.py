"""The nodes refuse bad input at start with the file, row or parameter and the reason."""

from pathlib import Path
import subprocess

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'default.yaml'
pytestmark = [pytest.mark.ros, pytest.mark.process]


def executable(pkg, exe):
    from ament_index_python.packages import get_package_prefix
    return str(Path(get_package_prefix(pkg)) / 'lib' / pkg / exe)


def run_node(pkg, exe, *ros_args):
    cmd = [executable(pkg, exe), '--ros-args', '--params-file', str(PARAMS), *ros_args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_governor_refuses_a_bad_pattern_with_file_row_and_reason(tmp_path):
    bad = tmp_path / 'bad.csv'
    bad.write_text('x,y\n0.0,0.0\n0.01,nan\n')
    proc = run_node('dualstage_governor', 'governor', '-p', f'pattern_file:={bad}')
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and 'row 3' in proc.stderr and 'not finite' in proc.stderr


def test_governor_refuses_a_target_outside_the_reach(tmp_path):
    bad = tmp_path / 'far.csv'
    bad.write_text('x,y\n0.0,0.0\n0.5,0.0\n')
    proc = run_node('dualstage_governor', 'governor', '-p', f'pattern_file:={bad}')
    assert proc.returncode == 2
    assert 'row 3' in proc.stderr and 'outside the reachable range' in proc.stderr


@pytest.mark.parametrize('pkg,exe', [('dualstage_mpc', 'mpc'), ('dualstage_fine', 'fine')])
def test_nodes_refuse_an_out_of_range_parameter(pkg, exe):
    proc = run_node(pkg, exe, '-p', 'coarse.x.u_max_nm:=-1.0')
    assert proc.returncode == 2
    assert 'u_max_nm' in proc.stderr and 'must be > 0' in proc.stderr
