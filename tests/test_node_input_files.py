"""A node given a bad params file or pattern answers with one line and exit 2 (issue 14.3)."""

import os
from pathlib import Path
import re
import subprocess

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'default.yaml'
GRID = ROOT / 'config' / 'patterns' / 'grid.csv'
pytestmark = pytest.mark.ros


def executable(pkg, exe):
    from ament_index_python.packages import get_package_prefix
    return str(Path(get_package_prefix(pkg)) / 'lib' / pkg / exe)


def run(pkg, exe, *ros_args):
    return subprocess.run([executable(pkg, exe), '--ros-args', *ros_args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('make, reason', [
    (lambda p: p.write_bytes(bytes(range(256))), 'not UTF-8 text'),
    (lambda p: p.write_bytes(b''), 'params file is empty'),
    (lambda p: os.mkfifo(p), 'params file is a FIFO'),
    (lambda p: p.write_text('/**:\n  ros__parameters:\n    a: &a [1]\n    b: *a\n'),
     r'alias \*a refused'),
])
def test_mpc_refuses_a_bad_params_file_in_one_line(tmp_path, make, reason):
    path = tmp_path / 'params.yaml'
    make(path)
    proc = run('dualstage_mpc', 'mpc', '--params-file', str(path))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f'error: {path}: ')
    assert 'Traceback' not in proc.stderr
    assert re.search(reason, proc.stderr), proc.stderr


def test_governor_refuses_a_fifo_as_pattern(tmp_path):
    pipe = tmp_path / 'pattern.csv'
    os.mkfifo(pipe)
    proc = run('dualstage_governor', 'governor', '--params-file', str(PARAMS), '-p',
               f'pattern_file:={pipe}')
    assert proc.returncode == 2, proc.stderr
    assert f'{pipe}: pattern file is a FIFO' in proc.stderr and 'Traceback' not in proc.stderr


@pytest.mark.parametrize('pkg, exe', [('dualstage_governor', 'governor'),
                                      ('dualstage_sim', 'sim')])
def test_help_names_the_required_pattern_file(pkg, exe):
    proc = subprocess.run([executable(pkg, exe), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0
    assert 'required ROS arguments:' in proc.stdout and 'pattern_file' in proc.stdout
