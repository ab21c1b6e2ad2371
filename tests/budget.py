"""
Hypothesis example budgets: the full count in `make test`, fewer in `make test-fast`.

`make test-fast` sets DUALSTAGE_TEST_FAST=1. Every property test that uses examples() is
derandomized, so the fast slice runs a fixed subset of the same generated cases (the first
ones), on any machine; the full suite runs them all.
"""

import os

FAST = os.environ.get('DUALSTAGE_TEST_FAST') == '1'


def examples(full: int, fast: int) -> int:
    """Return max_examples: `full`, or `fast` under make test-fast."""
    return fast if FAST else full
