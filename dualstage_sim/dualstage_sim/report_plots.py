"""PNG plots of a run in the manner of the paper's Figs. 7-11 (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
matplotlib.use('Agg')
from matplotlib.collections import LineCollection  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dualstage_sim.trajectory import Trajectory  # noqa: E402

AXIS_NAMES = ('x', 'y')


def _limit_lines(ax, bound: float, label: str) -> None:
    ax.axhline(bound, color='k', ls='--', lw=0.8, label=label)
    ax.axhline(-bound, color='k', ls='--', lw=0.8)


def plot_xy_path(traj: Trajectory, path: Path) -> Path:
    """Fig. 7: ref and coarse XY path, the coarse coloured by its speed, with the targets."""
    ys = traj.coarse_pos_m
    speed = np.linalg.norm(traj.coarse_vel_mps, axis=1)
    fig, ax = plt.subplots(figsize=(8, 6))
    ax.plot(traj.ref_pos_m[:, 0], traj.ref_pos_m[:, 1], color='0.6', lw=0.6,
            label='ref (beam target)')
    if len(ys) > 1:
        seg = np.stack([ys[:-1], ys[1:]], axis=1)
        lc = LineCollection(seg, cmap='jet_r', linewidths=1.6)
        lc.set_array(speed[:-1])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label='coarse speed |v_s| [m/s]')
    ax.plot(traj.targets_m[:, 0], traj.targets_m[:, 1], 'k+', ms=7, label='targets P(i)')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'XY path (coarse peak speed {speed.max() if speed.size else 0:.3f} m/s)')
    ax.set_aspect('equal', adjustable='datalim')
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_axis_tracking(traj: Trajectory, axis: int, path: Path) -> Path:
    """Figs. 8-9: ref, coarse reference ys_bar and coarse position y_s along one axis."""
    fig, ax = plt.subplots(figsize=(9, 4))
    t = traj.t_s
    ax.plot(t, traj.ref_pos_m[:, axis], lw=0.8, label='ref')
    if len(traj.ys_bar_next_m):
        ax.plot(traj.step_t_s + float(traj.ts_s), traj.ys_bar_next_m[:, axis],
                lw=0.8, ls=':', label='ys_bar(k+1)')
    ax.plot(t, traj.coarse_pos_m[:, axis], lw=1.2, label='coarse y_s')
    ax.set_xlabel('t [s]')
    ax.set_ylabel(f'{AXIS_NAMES[axis]} [m]')
    ax.set_title(f'Reference and coarse stage trajectory ({AXIS_NAMES[axis].upper()} axis)')
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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


def write_plots(traj: Trajectory, out_dir: str | Path) -> list[Path]:
    """Write every plot of a run into out_dir (created); return the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [plot_xy_path(traj, out / 'xy_path.png')]
    for i, name in enumerate(AXIS_NAMES):
        files.append(plot_axis_tracking(traj, i, out / f'tracking_{name}.png'))
    for i, name in enumerate(AXIS_NAMES):
        files.append(plot_coarse_limits(traj, i, out / f'coarse_limits_{name}.png'))
    files.append(plot_fine_stroke(traj, out / 'fine_stroke.png'))
    return files
