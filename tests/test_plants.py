"""Tests for dualstage_sim.plants: exact ZOH plants against analytic step responses."""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_common.plant_config import AxisPair, CoarseAxisConfig, FineAxisConfig
from dualstage_common.plant_config import PlantConfig, TimingConfig
from dualstage_sim.plants import CoarsePlant, DualStagePlant, FinePlant


def coarse_step(axis: CoarseAxisConfig, u: float, t: float) -> tuple[float, float]:
    """Return position and velocity of J y'' + b y' = L u from rest (textbook forms)."""
    force = axis.gain_n_per_nm * u
    if axis.damping_nspm == 0.0:
        return force * t * t / (2 * axis.inertia_kg), force * t / axis.inertia_kg
    tau = axis.inertia_kg / axis.damping_nspm
    x = t / tau
    if x < 0.1:
        # x - 1 + exp(-x) by its series: the closed form cancels catastrophically here.
        rest = sum((-x) ** n / math.factorial(n) for n in range(2, 14))
    else:
        rest = x - 1.0 + math.exp(-x)
    pos = force / axis.inertia_kg * tau * tau * rest
    return pos, -force / axis.damping_nspm * math.expm1(-x)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(j=st.floats(1.0, 200.0), b=st.one_of(st.just(0.0), st.floats(1e-3, 500.0)),
       u=st.floats(-2.0, 2.0), dt=st.floats(1e-4, 5e-3), substeps=st.integers(1, 5))
def test_coarse_plant_matches_analytic_step(j, b, u, dt, substeps):
    axis = CoarseAxisConfig(inertia_kg=j, damping_nspm=b)
    plant = CoarsePlant(axis, dt, substeps)
    plant.reset(0.0, 0.0)
    n = 40
    for _ in range(n):
        plant.advance(u)
    pos, vel = coarse_step(axis, u, n * dt)
    scale = abs(axis.gain_n_per_nm * u) / j + 1e-12
    assert plant.pos_m == pytest.approx(pos, abs=1e-11 * scale)
    assert plant.vel_mps == pytest.approx(vel, abs=1e-10 * scale)
    assert plant.acc_mps2 == pytest.approx(
        (axis.gain_n_per_nm * u - b * plant.vel_mps) / j, rel=1e-12, abs=1e-12)


def test_fine_plant_matches_analytic_step():
    axis = FineAxisConfig(omega_radps=600.0, zeta=0.3)
    plant = FinePlant(axis, 1e-3, substeps=4)
    plant.reset(0.0, 0.0)
    wd = 600.0 * math.sqrt(1 - 0.09)
    for i in range(1, 81):
        plant.advance(2e-3)
        t = i * 1e-3
        env = math.exp(-0.3 * 600.0 * t)
        pos = 2e-3 * (1 - env * (math.cos(wd * t) + 0.3 / math.sqrt(0.91) * math.sin(wd * t)))
        assert plant.pos_m == pytest.approx(pos, abs=1e-13)
    w = axis.omega_radps
    assert plant.acc_mps2 == pytest.approx(
        w * w * (2e-3 - plant.pos_m) - 2 * axis.zeta * w * plant.vel_mps)


def test_substeps_change_only_the_peaks():
    axis = FineAxisConfig(omega_radps=3000.0, zeta=0.1)
    coarse, fine = FinePlant(axis, 1e-3, 1), FinePlant(axis, 1e-3, 16)
    for p in (coarse, fine):
        p.reset(0.0, 0.0)
    peak_1, peak_16 = 0.0, 0.0
    for _ in range(5):
        coarse.advance(1e-3)
        fine.advance(1e-3)
        assert fine.pos_m == pytest.approx(coarse.pos_m, abs=1e-15)
        assert fine.vel_mps == pytest.approx(coarse.vel_mps, abs=1e-12)
        peak_1, peak_16 = max(peak_1, coarse.peak_speed_mps), max(peak_16, fine.peak_speed_mps)
        assert fine.peak_speed_mps >= abs(fine.vel_mps)
    # The lightly damped stage rings within a tick: only the substeps see the true peak,
    # which is the first velocity maximum of the step response at t = pi / (2 wd) scaled.
    wd = 3000.0 * math.sqrt(1 - 0.01)
    true_peak = 1e-3 * 3000.0 / math.sqrt(0.99) * math.exp(
        -0.1 * 3000.0 * math.atan2(math.sqrt(0.99), 0.1) / wd) * math.sqrt(0.99)
    assert peak_16 > peak_1
    assert peak_16 == pytest.approx(true_peak, rel=0.02)


def test_dual_stage_plant_beam_is_the_sum():
    plant_cfg = PlantConfig(TimingConfig(), AxisPair(CoarseAxisConfig(), CoarseAxisConfig()),
                            AxisPair(FineAxisConfig(), FineAxisConfig()))
    plant = DualStagePlant(plant_cfg, substeps=2)
    plant.reset((0.01, -0.02), (0.0, 0.1), (1e-3, 0.0))
    for _ in range(7):
        plant.advance((0.2, -0.1), (2e-3, -1e-3))
    np.testing.assert_allclose(plant.beam_pos_m, plant.coarse_pos_m + plant.fine_pos_m)
    assert plant.tick == 7
    assert plant.time_s == pytest.approx(7 * plant_cfg.timing.tf_s)
    single = CoarsePlant(plant_cfg.coarse.y, plant_cfg.timing.tf_s)
    single.reset(-0.02, 0.1)
    for _ in range(7):
        single.advance(-0.1)
    assert plant.coarse_pos_m[1] == pytest.approx(single.pos_m, abs=1e-15)


def test_plants_reject_bad_arguments():
    with pytest.raises(ValueError):
        CoarsePlant(CoarseAxisConfig(), 0.0)
    with pytest.raises(ValueError):
        FinePlant(FineAxisConfig(), 1e-3, substeps=0)
