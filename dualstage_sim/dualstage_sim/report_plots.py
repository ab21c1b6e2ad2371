"""PNG plots of a run in the manner of the paper's Figs. 7-11 (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib
matplotlib.use('Agg')
from matplotlib.collections import LineCollection  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from mpl_toolkits.axes_grid1 import make_axes_locatable  # noqa: E402
import numpy as np  # noqa: E402

from dualstage_sim.trajectory import Trajectory  # noqa: E402

AXIS_NAMES = ('x', 'y')


def _limit_lines(ax, bound: float, label: str) -> None:
    ax.axhline(bound, color='k', ls='--', lw=0.8, label=label)
    ax.axhline(-bound, color='k', ls='--', lw=0.8)


def _fit_limits(ax, points: np.ndarray, margin: float = 0.06) -> None:
    """Set equal-scale x/y limits that just hold `points` (N, 2), plus a margin on each side."""
    points = points[np.all(np.isfinite(points), axis=1)]
    if not len(points):
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 1e-4) * (1 + margin)  # a 1-point pattern: +-0.1 mm
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_aspect('equal', adjustable='box')


def _save(fig, path: Path, **kwargs) -> Path:
    fig.savefig(path, dpi=120, **kwargs)
    plt.close(fig)
    return path


def plot_xy_path(traj: Trajectory, path: Path) -> Path:
    """Fig. 7 as a PNG (xy_path_figure)."""
    return _save(xy_path_figure(traj), path, bbox_inches='tight')


def xy_path_figure(traj: Trajectory):
    """
    Fig. 7: ref and coarse XY path, the coarse coloured by its speed, with the targets.

    The axes just hold the targets and both paths (equal scale, a 6 % margin).
    """
    ys = traj.coarse_pos_m
    speed = np.linalg.norm(traj.coarse_vel_mps, axis=1)
    extent = np.concatenate([traj.targets_m, traj.ref_pos_m, ys])
    span = np.ptp(extent, axis=0) if len(extent) else np.ones(2)
    aspect = float(np.clip(span[1] / max(span[0], 1e-9), 0.3, 1.5))  # figure follows data
    fig, ax = plt.subplots(figsize=(9, 1.8 + 7.0 * aspect))
    ax.plot(traj.ref_pos_m[:, 0], traj.ref_pos_m[:, 1], color='0.6', lw=0.6,
            label='ref (beam target)')
    if len(ys) > 1:
        seg = np.stack([ys[:-1], ys[1:]], axis=1)
        lc = LineCollection(seg, cmap='jet_r', linewidths=1.6)
        lc.set_array(speed[:-1])
        ax.add_collection(lc)
        _fit_limits(ax, extent)
        bar = make_axes_locatable(ax).append_axes('right', size='2.5%', pad=0.12)
        fig.colorbar(lc, cax=bar, label='coarse speed |v_s| [m/s]')
    ax.plot(traj.targets_m[:, 0], traj.targets_m[:, 1], 'k+', ms=7, label='targets P(i)')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'XY path (coarse peak speed {speed.max() if speed.size else 0:.3f} m/s)')
    _fit_limits(ax, extent)
    ax.legend(loc='upper left', bbox_to_anchor=(0.0, -0.12), ncol=3, fontsize=8,
              frameon=False)
    fig.tight_layout()
    return fig


def plot_axis_tracking(traj: Trajectory, axis: int, path: Path) -> Path:
    """Figs. 8-9 as a PNG (axis_tracking_figure)."""
    return _save(axis_tracking_figure(traj, axis), path)


def axis_tracking_figure(traj: Trajectory, axis: int):
    """
    Figs. 8-9: ref, ys_bar and y_s along one axis, with the split between the stages.

    Top: ref, the coarse reference ys_bar and the coarse position y_s [m]. Middle: ref - y_s,
    what the fine stage must cover (eq. 1), against its stroke +-d_max,f [mm]. Bottom: the
    beam error ref - (y_s + y_f) that remains [um]: the two errors differ by three orders
    of magnitude, so each has its own panel and scale.
    """
    name = AXIS_NAMES[axis]
    t = traj.t_s
    ref = traj.ref_pos_m[:, axis]
    ys = traj.coarse_pos_m[:, axis]
    beam = ys + traj.fine_pos_m[:, axis]
    fig, (ax, ax_split, ax_beam) = plt.subplots(
        3, 1, figsize=(9, 7.5), sharex=True, gridspec_kw={'height_ratios': [2.2, 1.2, 1.2]})
    ax.plot(t, ref, lw=0.8, label='ref')
    if len(traj.ys_bar_next_m):
        ax.plot(traj.step_t_s + float(traj.ts_s), traj.ys_bar_next_m[:, axis],
                lw=0.8, ls=':', label='ys_bar(k+1)')
    ax.plot(t, ys, lw=1.2, label='coarse y_s')
    ax.set_ylabel(f'{name} [m]')
    ax.set_title(f'Reference, coarse stage and the split between the stages '
                 f'({name.upper()} axis)')
    ax.legend(loc='best', fontsize=8)
    ax_split.plot(t, (ref - ys) * 1e3, lw=0.8, color='tab:purple',
                  label='ref - y_s (fine stage share)')
    stroke_mm = float(traj.fine_stroke_m[axis]) * 1e3
    _limit_lines(ax_split, stroke_mm, 'd_max,f')
    ax_split.set_ylabel('ref - y_s [mm]')
    ax_split.legend(loc='upper right', fontsize=8)
    ax_beam.plot(t, (ref - beam) * 1e6, lw=0.8, color='tab:red',
                 label='ref - (y_s + y_f) (beam error)')
    _limit_lines(ax_beam, float(traj.target_tol_m) * 1e6, 'target tolerance')
    ax_beam.set_ylabel('beam error [um]')
    ax_beam.set_xlabel('t [s]')
    ax_beam.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    return fig


def plot_coarse_limits(traj: Trajectory, axis: int, path: Path) -> Path:
    """Figs. 10-11: coarse position, velocity and torque with their limits (5a, 5b)."""
    t = traj.t_s
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    rows = (('coarse_pos_m', 'coarse_stroke_m', 'position [m]', 'd_max,s'),
            ('coarse_vel_mps', 'coarse_v_max_mps', 'velocity [m/s]', 'v_max,s'),
            ('torque_nm', 'coarse_u_max_nm', 'torque [N m]', 'u_max,s'))
    for ax, (key, lim, label, lim_label) in zip(axes, rows):
        ax.plot(t, getattr(traj, key)[:, axis], lw=1.0)
        _limit_lines(ax, float(getattr(traj, lim)[axis]), lim_label)
        ax.set_ylabel(label)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('t [s]')
    axes[0].set_title(f'Coarse stage and its limits ({AXIS_NAMES[axis].upper()} axis)')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_fine_stroke(traj: Trajectory, path: Path) -> Path:
    """Fine stroke margin: ref - y_s (eq. 1) per axis against +-d_max,f and the tightened d."""
    t = traj.t_s
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, traj.ref_pos_m[:, i] - traj.coarse_pos_m[:, i], lw=0.8,
                label='ref - y_s')
        _limit_lines(ax, float(traj.fine_stroke_m[i]), 'd_max,f')
        if len(traj.stroke_bound_m):
            d = float(np.min(traj.stroke_bound_m[:, i]))
            ax.axhline(d, color='tab:red', ls=':', lw=0.8, label='tightened d')
            ax.axhline(-d, color='tab:red', ls=':', lw=0.8)
        ax.set_ylabel(f'{AXIS_NAMES[i]} [m]')
        ax.legend(loc='upper right', fontsize=8)
    axes[0].set_title('Fine stroke: ref - y_s against the fine stage stroke')
    axes[-1].set_xlabel('t [s]')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_writers(traj: Trajectory) -> list[tuple[str, Callable[[Path], Path]]]:
    """Return (file name, draw(path) -> path) for every plot of a run, in write_plots order."""
    writers: list[tuple[str, Callable[[Path], Path]]] = [
        ('xy_path.png', lambda path: plot_xy_path(traj, path))]
    for i, name in enumerate(AXIS_NAMES):
        writers.append((f'tracking_{name}.png',
                        lambda path, i=i: plot_axis_tracking(traj, i, path)))
    for i, name in enumerate(AXIS_NAMES):
        writers.append((f'coarse_limits_{name}.png',
                        lambda path, i=i: plot_coarse_limits(traj, i, path)))
    writers.append(('fine_stroke.png', lambda path: plot_fine_stroke(traj, path)))
    return writers


def write_plots(traj: Trajectory, out_dir: str | Path) -> list[Path]:
    """Write every plot of a run into out_dir (created); return the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [draw(out / name) for name, draw in plot_writers(traj)]
