"""
Paths of a checkout for the bench scripts, and the project's sources on sys.path.

Imported first by every bench script (bench/ is on sys.path: it is the script's folder, and
run_all puts it there): the cores are used from the source tree, as the tests do, and the
tests' helpers (tests/mpc_reference.py, graph_harness.py) are importable.
"""

from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ('dualstage_common', 'dualstage_governor', 'dualstage_mpc', 'dualstage_fine',
           'dualstage_sim', 'dualstage_bag', 'dualstage_bringup', 'tests', 'bench')
for _folder in reversed(SOURCES):
    if str(ROOT / _folder) not in sys.path:
        sys.path.insert(0, str(ROOT / _folder))

DEFAULT_PARAMS = ROOT / 'config' / 'default.yaml'
PATTERN_DIR = ROOT / 'config' / 'patterns'
DEFAULT_PATTERN = PATTERN_DIR / 'grid.csv'
