#!/usr/bin/env python3
"""
Rewrite the ROS 2 wheels' baked build paths in $VIRTUAL_ENV/share/*/cmake/*.cmake.

The ros-jazzy-* wheels are built in a manylinux container whose interpreter lives in
/opt/python/cpXY-cpXY. Their CMake export files name that interpreter's include directory
(Python.h) and site-packages (the numpy include directory), so CMake refuses the imported
targets ("includes non-existent path"). Point both at this interpreter's paths. Idempotent:
a second run finds nothing to rewrite.

A rewritten file is a new file renamed over the old one, never an edit in place: uv installs
the venv's files as hard links to its cache (tools/bootstrap.sh), and an edit in place would
change the cached wheel for every other venv.

Usage: python tools/repair_cmake_paths.py [PREFIX]   (default: sys.prefix, i.e. the venv)
"""

import os
from pathlib import Path
import re
import sys
import sysconfig

INCLUDE = re.compile(r'/opt/python/cp3\d+-cp3\d+t?/include/python3\.\d+t?')
SITE = re.compile(r'/opt/python/cp3\d+-cp3\d+t?/lib/python3\.\d+t?/site-packages')


def replace_file(path: Path, text: str) -> None:
    """Put TEXT at PATH as a new file (same mode), leaving other links to the old one alone."""
    tmp = path.with_name(f'.{path.name}.repair-{os.getpid()}')
    try:
        tmp.write_text(text)
        os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def main(argv):
    """Rewrite the paths under PREFIX/share and print how many files changed."""
    prefix = Path(argv[1] if len(argv) > 1 else sys.prefix)
    paths = sysconfig.get_paths(vars={'base': str(prefix), 'platbase': str(prefix)})
    include, purelib = sysconfig.get_paths()['include'], paths['purelib']
    changed = 0
    for path in sorted(prefix.glob('share/*/cmake/*.cmake')):
        text = path.read_text()
        new = SITE.sub(purelib, INCLUDE.sub(include, text))
        if new != text:
            replace_file(path, new)
            changed += 1
    print(f'repair_cmake_paths: {changed} file(s) rewritten under {prefix}/share '
          f'(include={include}, site-packages={purelib})')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
