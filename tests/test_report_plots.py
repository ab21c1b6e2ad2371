"""The report figures: the tracking plot shows the split between the stages, XY fits."""

from pathlib import Path

import numpy as np
import pytest

from dualstage_sim.report_plots import axis_tracking_figure, write_plots, xy_path_figure

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope='module')
def traj():
    from dualstage_sim.closed_loop import run
    from dualstage_sim.scenario import Scenario
    scenario = Scenario.from_yaml(ROOT / 'config' / 'default.yaml')
    pattern = scenario.load_pattern(ROOT / 'config' / 'patterns' / 'irregular.csv')
    return run(scenario, pattern, progress=False).trajectory


def line(ax, label):
    (found,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return found


@pytest.mark.parametrize('axis', [0, 1])
def test_tracking_figure_has_the_split_between_the_stages(traj, axis):
    import matplotlib.pyplot as plt
    fig = axis_tracking_figure(traj, axis)
    top, split, beam = fig.axes
    ref, ys = traj.ref_pos_m[:, axis], traj.coarse_pos_m[:, axis]
    np.testing.assert_array_equal(line(top, 'ref').get_ydata(), ref)
    np.testing.assert_array_equal(line(top, 'coarse y_s').get_ydata(), ys)
    share = line(split, 'ref - y_s (fine stage share)').get_ydata()
    np.testing.assert_allclose(share, (ref - ys) * 1e3, rtol=0, atol=1e-12)
    error = line(beam, 'ref - (y_s + y_f) (beam error)').get_ydata()
    np.testing.assert_allclose(error, (ref - ys - traj.fine_pos_m[:, axis]) * 1e6,
                               rtol=0, atol=1e-9)
    # the fine stroke limit is drawn in the split panel, in its unit
    stroke_mm = float(traj.fine_stroke_m[axis]) * 1e3
    assert line(split, 'd_max,f').get_ydata()[0] == pytest.approx(stroke_mm)
    assert np.max(np.abs(share)) <= stroke_mm  # and the run respects it
    plt.close(fig)


def test_xy_figure_range_fits_the_pattern(traj):
    import matplotlib.pyplot as plt
    fig = xy_path_figure(traj)
    ax = fig.axes[0]
    points = np.concatenate([traj.targets_m, traj.ref_pos_m, traj.coarse_pos_m])
    lo, hi = points.min(axis=0), points.max(axis=0)
    for (a, b), low, high in zip((ax.get_xlim(), ax.get_ylim()), lo, hi):
        assert a < low and b > high  # every point inside
        assert (b - a) <= 1.07 * (high - low) + 1e-9  # no more than the 6 % margin
    plt.close(fig)


def test_write_plots_writes_every_figure(traj, tmp_path):
    files = write_plots(traj, tmp_path)
    assert sorted(f.name for f in files) == [
        'coarse_limits_x.png', 'coarse_limits_y.png', 'fine_stroke.png', 'tracking_x.png',
        'tracking_y.png', 'xy_path.png']
    assert all(f.stat().st_size > 10_000 for f in files)
