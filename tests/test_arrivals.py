"""Tests for dualstage_sim.arrivals: per-target arrival records, streaming and offline."""

import dataclasses

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from dualstage_sim.arrivals import ArrivalDetector, arrival_band_m, ArrivalStream
from dualstage_sim.arrivals import arrival_disagreements, arrivals_of_trajectory
from dualstage_sim.arrivals import missed_targets, TargetArrival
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


def stream_of(traj, band_m=None, file_index=None):
    """Return an ArrivalStream over traj's targets (band: arrival_band_m(0, TF))."""
    band = arrival_band_m(0.0, TF) if band_m is None else band_m
    return ArrivalStream(ArrivalDetector(traj['targets_m'], band, float(traj['target_tol_m']),
                                         file_index=file_index))


def path_stream(file_index=None):
    """Return (trajectory of path(), its ref, its beam, a stream_of it) for the stream tests."""
    traj = trajectory(path())
    beam = traj['coarse_pos_m'] + traj['fine_pos_m']
    return traj, traj['ref_pos_m'], beam, stream_of(traj, file_index=file_index)


def test_stream_pairs_ref_and_beam_whichever_comes_first():
    # the ref of a period comes ahead of its states, or (late) after them: same arrivals
    traj = trajectory(path())
    ref = traj['ref_pos_m']
    beam = traj['coarse_pos_m'] + traj['fine_pos_m']
    expected = arrivals_of_trajectory(traj)
    for lead in (10, 0, -7):            # ref this many ticks ahead of the beam (< 0: behind)
        stream = stream_of(traj)
        got = []
        n = len(ref)
        for t in range(-abs(lead), n + abs(lead)):
            if 0 <= t + max(lead, 0) < n:
                got += stream.on_ref(t + max(lead, 0), ref[t + max(lead, 0)])
            if 0 <= t - max(-lead, 0) < n:
                got += stream.on_beam(t - max(-lead, 0), beam[t - max(-lead, 0)])
        got += stream.finish()
        assert got == expected, lead
        assert stream.next_tick == n and stream.pending == 0 and stream.ignored == 0


def test_stream_settles_an_arrival_at_its_tick_once_both_halves_are_there():
    _, ref, beam, stream = path_stream(file_index=[4, 7, 2])
    for i in range(15):
        assert [a.index for a in stream.on_ref(i, ref[i])] == []
    settled = {}
    for i in range(15):
        for a in stream.on_beam(i, beam[i]):
            settled[i] = a.index
    # target 0 at tick 0, target 1 (file row 7) as soon as tick 14 (ref on it) is paired
    assert settled == {0: 4, 14: 7}


def test_stream_ignores_duplicates_and_old_ticks_and_finishes_once():
    _, ref, beam, stream = path_stream()
    assert len(stream.on_ref(0, ref[0]) + stream.on_beam(0, beam[0])) == 1
    assert stream.on_beam(0, beam[0]) == [] and stream.on_ref(0, ref[0]) == []
    for i in (1, 2, 3):
        stream.on_ref(i, ref[i])
    assert stream.on_ref(3, (9.0, 9.0)) == []      # a second sample of tick 3: ignored
    assert stream.ignored == 3 and stream.pending == 3 and stream.next_tick == 1
    with pytest.raises(ValueError, match='negative'):
        stream.on_beam(-1, (0.0, 0.0))
    for i in range(1, len(ref)):
        if i > 3:
            stream.on_ref(i, ref[i])
        stream.on_beam(i, beam[i])
    assert stream.lost_refs == 0
    assert stream.finish() == [] and stream.finish() == []
    assert stream.on_beam(len(ref), beam[-1]) == []    # after the end: ignored


def test_a_lost_ref_sample_never_stalls_the_stream():
    # refs of ticks 12-16 lost (an overflowing queue): target 1, on which ref rests exactly
    # at tick 14, is settled among the ticks received, and target 2 still arrives
    traj, ref, beam, stream = path_stream()
    got = []
    for i in range(len(ref)):
        got += stream.on_beam(i, beam[i])
        if not 12 <= i <= 16:
            got += stream.on_ref(i, ref[i])
    got += stream.finish()
    assert [a.visit for a in got] == [0, 1, 2] and stream.lost_refs == 5
    assert got[1].tick not in range(12, 17) and got[2] == arrivals_of_trajectory(traj)[2]


def test_a_late_ref_sample_replaces_the_lost_one_before_its_tick_is_fed():
    traj, ref, beam, stream = path_stream()
    got = []
    for i in range(len(ref)):          # the refs first (the governor runs ahead) ...
        if i != 14:
            got += stream.on_ref(i, ref[i])
        if i == 20:
            got += stream.on_ref(14, ref[14])     # ... tick 14's out of order
    assert got == [] and stream.pending == len(ref)
    for i in range(len(ref)):
        got += stream.on_beam(i, beam[i])
    got += stream.finish()
    assert got == arrivals_of_trajectory(traj) and stream.lost_refs == 0


def test_stream_drops_unpaired_ticks_at_the_end_and_leaves_their_target_out():
    # the governor went silent before target 2's arrival: no ref, no arrival for it
    _, ref, beam, stream = path_stream()
    got = []
    for i in range(len(ref)):
        if i < 20:
            got += stream.on_ref(i, ref[i])
        got += stream.on_beam(i, beam[i])
    got += stream.finish()
    assert [a.visit for a in got] == [0, 1] and stream.pending == 0


@pytest.fixture(scope='module')
def irregular_run():
    """Return (Trajectory, Pattern) of the offline run of the irregular config pattern."""
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    from graph_harness import DEFAULT_PARAMS, IRREGULAR
    scenario = Scenario.from_yaml(DEFAULT_PARAMS)
    pattern = scenario.load_pattern(IRREGULAR)
    return run(scenario, pattern, progress=False).trajectory, pattern


@pytest.mark.parametrize('extra_band_m', [0.0, 5e-6])
def test_a_wider_stream_band_gives_the_offline_arrivals(irregular_run, extra_band_m):
    # The sim's band is fixed before the run (from the governor's ref acceleration limit),
    # the offline one from the largest |ref''| recorded (here the same): a band that wide or
    # wider settles the same arrivals on the irregular pattern (a revisit included).
    t, pattern = irregular_run
    offline = arrivals_of_trajectory(t)
    acc = float(np.max(np.abs(t.ref_acc_mps2)))
    band = arrival_band_m(acc, float(t.tf_s)) + extra_band_m
    stream = ArrivalStream(ArrivalDetector(t.targets_m, band, float(t.target_tol_m),
                                           file_index=t.visit_order))
    beam = t.coarse_pos_m + t.fine_pos_m
    got = []
    for i in range(t.ticks):
        got += stream.on_beam(i, beam[i]) + stream.on_ref(i, t.ref_pos_m[i])
    got += stream.finish()
    assert len(offline) == len(pattern) and got == offline


def test_disagreements_name_each_visit_that_differs():
    a = [TargetArrival(0, 0, 0, (0.0, 0.0), True), TargetArrival(3, 1, 14, (1e-6, 0.0), True)]
    assert arrival_disagreements(a, a) == []
    near = [a[0], dataclasses.replace(a[1], beam_error_m=(1e-6 + 5e-10, 0.0))]
    assert arrival_disagreements(a, near) == []          # within 1e-9 m
    far = [a[0], dataclasses.replace(a[1], beam_error_m=(1e-6 + 2e-9, 0.0))]
    assert len(arrival_disagreements(a, far)) == 1
    late = [a[0], dataclasses.replace(a[1], tick=15)]
    assert arrival_disagreements(a, late)[0].startswith('visit 1: recorded target 3 tick 14')
    assert arrival_disagreements(a[:1], a) == ['target 3 (visit 1): no arrival recorded']
    assert arrival_disagreements(a, a[:1]) == [
        'target 3 (visit 1): no arrival computed from the trajectory']


def test_missed_targets_are_named_by_file_row_in_visit_order():
    arrivals = [TargetArrival(5, 0, 0, (0.0, 0.0), True),
                TargetArrival(2, 1, 14, (2e-5, -1e-6), False)]
    assert missed_targets(arrivals, [5, 2, 7]) == [
        'target 2: beam error 2e-05 m at its arrival tick 14 (x 2e-05 m, y -1e-06 m)',
        'target 7: never arrived (the run ended first)']
    assert missed_targets(arrivals, [5, 2, 7], lambda i: f'target {i} (row {i + 2})',
                          1e-5) == [
        'target 2 (row 4): beam error 2e-05 m > sim.target_tol_m 1e-05 m at its arrival '
        'tick 14 (x 2e-05 m, y -1e-06 m)', 'target 7 (row 9): never arrived (the run ended '
        'first)']
    assert missed_targets(arrivals[:1], [5]) == []


def test_arrivals_from_messages_in_visit_order_duplicates_dropped_none_without_topic():
    from types import SimpleNamespace

    from dualstage_common import topics
    from dualstage_sim.recording import arrivals_from_messages

    def msg(index, visit, tick, reached=True):
        return SimpleNamespace(target_index=index, visit_index=visit, tick=tick,
                               beam_error_x_m=1e-7 * visit, beam_error_y_m=-2e-7,
                               reached=reached)
    state = SimpleNamespace(step=0)
    messages = [(topics.STATE, state), (topics.ARRIVALS, msg(4, 1, 30, False)),
                (topics.ARRIVALS, msg(0, 0, 0)), (topics.ARRIVALS, msg(9, 1, 31))]
    assert arrivals_from_messages(messages) == [
        TargetArrival(0, 0, 0, (0.0, -2e-7), True), TargetArrival(4, 1, 30, (1e-7, -2e-7), False)]
    assert arrivals_from_messages([(topics.STATE, state)]) is None


def test_report_lines_warn_on_disagreement_and_name_missed_rows():
    from dualstage_sim.report_cli import arrival_lines
    offset = np.zeros((len(path()), 2))
    offset[29, 1] = 2e-5
    traj = trajectory(path(), offset)
    own = arrivals_of_trajectory(traj)
    assert arrival_lines(traj, None) == [
        'target missed (from the trajectory arrivals, index in the pattern file): target 2: '
        'beam error 2e-05 m at its arrival tick 29 (x 0 m, y -2e-05 m)']
    recorded = own[:2]                    # the sim published no arrival for the last target
    lines = arrival_lines(traj, recorded)
    assert lines[0].startswith('warning: the recorded arrivals differ') and 'visit 2' in lines[0]
    assert lines[1] == ('target missed (recorded arrivals, index in the pattern file): '
                        'target 2: never arrived (the run ended first)')
