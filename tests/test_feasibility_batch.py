"""ChainChecker.first_violations: many chains in one product, the answers of one at a time."""

import numpy as np

from dualstage_common.plant_config import PlantConfig
from dualstage_governor.feasibility import (AxisFeasibilityModel, ChainChecker, ROW_WIDTH,
                                            Violation)

PLANT = PlantConfig.from_params({})
DP, DV = 0.003, 0.05


def test_batched_chains_give_the_answer_of_each_chain_alone():
    models = tuple(AxisFeasibilityModel.from_plant(PLANT, a, DP, DV) for a in ('x', 'y'))
    checker = ChainChecker(models)
    rng = np.random.default_rng(7)
    chains = np.zeros((40, 3, ROW_WIDTH))
    chains[:, :, 12:14] = DV
    # small moves: some chains pass, some break Prop. 1 or eq. 19 at step 1 or 2
    chains[:, 1:, 0:4] = rng.normal(0.0, [2e-4, 2e-4, 2e-2, 2e-2], (40, 2, 4))
    chains[:, :, 8:10] = chains[:, :, 0:2] + rng.normal(0.0, 3e-3, (40, 3, 2))
    chains[:, 1:, 12:14] = rng.choice([0.5 * DV, DV, 2 * DV], (40, 2, 2))
    alone = [checker.first_violation(c) for c in chains]
    assert checker.first_violations(chains) == alone
    # both kinds occur, so the comparison covers passing and failing chains
    assert any(a is None for a in alone) and any(a is not None for a in alone)
    assert {a[2] for a in alone if a is not None} & {Violation.REACH, Violation.REF_END}
