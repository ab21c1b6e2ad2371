#!/usr/bin/env python3
"""
Rewrite the ROS 2 wheels' baked build paths in $VIRTUAL_ENV/share/*/cmake/*.cmake.

The ros-jazzy-* wheels are built in a manylinux container whose interpreter lives in
/opt/python/cpXY-cpXY. Their CMake export files name that interpreter's include directory
(Python.h) and site-packages (the numpy include directory), so CMake refuses the imported
targets ("includes non-existent path"). Point both at this interpreter's paths. Idempotent:
a second run finds nothing to rewrite.

Usage: python tools/repair_cmake_paths.py [PREFIX]   (default: sys.prefix, i.e. the venv)
"""

from pathlib import Path
import re
import sys
import sysconfig

INCLUDE = re.compile(r'/opt/python/cp3\d+-cp3\d+t?/include/python3\.\d+t?')
SITE = re.compile(r'/opt/python/cp3\d+-cp3\d+t?/lib/python3\.\d+t?/site-packages')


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
            path.write_text(new)
            changed += 1
    print(f'repair_cmake_paths: {changed} file(s) rewritten under {prefix}/share '
          f'(include={include}, site-packages={purelib})')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
