"""
The package layout's import rules (docs/internals.md, "Who imports whom"), from the sources.

No control package (governor, mpc, fine) imports another control package, dualstage_bag
imports no control package, and dualstage_common imports no other dualstage package than
the messages. Imports are read with ast from every module, including ones inside functions.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONTROL = ('dualstage_governor', 'dualstage_mpc', 'dualstage_fine')
ALLOWED = {
    'dualstage_common': {'dualstage_msgs'},
    'dualstage_governor': {'dualstage_common', 'dualstage_msgs'},
    'dualstage_mpc': {'dualstage_common', 'dualstage_msgs'},
    'dualstage_fine': {'dualstage_common', 'dualstage_msgs'},
    'dualstage_bag': {'dualstage_common', 'dualstage_msgs'},
}


def dualstage_imports(pkg: str) -> dict[str, set[str]]:
    """Return {module path: dualstage packages it imports} for a package's sources."""
    out = {}
    for path in sorted((ROOT / pkg / pkg).rglob('*.py')):
        tree = ast.parse(path.read_text(), str(path))
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            found |= {n.split('.')[0] for n in names if n.startswith('dualstage_')}
        out[str(path.relative_to(ROOT))] = found - {pkg}
    return out


def test_the_reader_sees_imports():
    # the test must be able to fail: the sim does import the control packages
    found = set().union(*dualstage_imports('dualstage_sim').values())
    assert set(CONTROL) <= found


@pytest.mark.parametrize('pkg', sorted(ALLOWED))
def test_package_imports_only_what_the_layout_allows(pkg):
    bad = {m: sorted(found - ALLOWED[pkg]) for m, found in dualstage_imports(pkg).items()
           if found - ALLOWED[pkg]}
    assert not bad, f'{pkg} imports beyond {sorted(ALLOWED[pkg])}: {bad}'
