"""Tests for dualstage_sim.arrivals: per-target arrival records, streaming and offline."""

import dataclasses

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_sim.arrivals import ArrivalDetector, arrival_band_m, arrivals_of_trajectory
from dualstage_sim.metrics import compute_metrics, target_arrivals
from test_metrics import path, TF, trajectory


def test_each_target_has_its_tick_error_per_axis_and_reached():
    n = len(path())
    offset = np.zeros((n, 2))
    offset[29, 1] = 2e-5            # 20 um off in y at the last arrival tick only
    traj = trajectory(path(), offset)
    arrivals = arrivals_of_trajectory(traj)
    assert [a.tick for a in arrivals] == [0, 14, 29]
    assert [a.index for a in arrivals] == [0, 1, 2] and [a.visit for a in arrivals] == [0, 1, 2]
    assert [a.reached for a in arrivals] == [True, True, False]
    assert arrivals[2].beam_error_m == pytest.approx((0.0, -2e-5), abs=1e-15)
    assert compute_metrics(traj)['points_reached'] == 2


def test_streaming_gives_the_same_records_as_offline_and_the_file_index():
    traj = trajectory(path())
    ref = traj['ref_pos_m']
    beam = traj['coarse_pos_m'] + traj['fine_pos_m']
    det = ArrivalDetector(traj['targets_m'], arrival_band_m(0.0, TF), 1e-5, file_index=[4, 7, 2])
    streamed = []
    for i in range(len(ref)):
        streamed += [(i, a) for a in det.feed(i, ref[i], beam[i])]
    assert det.done
    # each arrival is settled no later than the first tick that leaves its band
    assert [(a.tick, a.index) for _, a in streamed] == [(0, 4), (14, 7), (29, 2)]
    # each is known at its own tick: ref lands exactly on the target there
    assert [i for i, _ in streamed] == [0, 14, 29]
    assert det.finish() == []


def test_a_target_never_reached_is_left_out_and_ticks_must_come_in_order():
    det = ArrivalDetector(np.array([[0.0, 0.0], [1.0, 0.0]]), 1e-9, 1e-5)
    assert len(det.feed(0, (0.0, 0.0), (0.0, 0.0))) == 1
    assert det.feed(1, (0.5, 0.0), (0.5, 0.0)) == []
    assert det.finish() == [] and not det.done
    with pytest.raises(ValueError):
        det.feed(5, (0.0, 0.0), (0.0, 0.0))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n_targets=st.integers(2, 6))
def test_offline_detector_agrees_with_the_metric_arrivals(seed, n_targets):
    # random rest-to-rest moves with revisits: both implementations pick the same ticks
    rng = np.random.default_rng(seed)
    pts = rng.choice([0.0, 0.003, 0.006], size=(n_targets, 2))
    segs = [np.tile(pts[0], (3, 1))]
    for j in range(1, n_targets):
        steps = int(rng.integers(0, 6))
        if steps:
            segs.append(np.linspace(pts[j - 1], pts[j], steps + 1)[1:])
        segs.append(np.tile(pts[j], (int(rng.integers(1, 4)), 1)))
    ref = np.concatenate(segs)
    traj = dataclasses.replace(trajectory(ref), targets_m=pts, dwell_s=np.zeros(n_targets),
                               visit_order=np.arange(n_targets))
    ticks = [a.tick for a in arrivals_of_trajectory(traj)]
    expected = target_arrivals(ref, traj['ref_acc_mps2'], pts, TF)
    assert ticks == [int(t) for t in expected if t >= 0]
