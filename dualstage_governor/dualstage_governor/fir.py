"""Non-causal FIR of eq. 10 that turns ref into the coarse reference ys_bar, with unit DC gain."""

from __future__ import annotations

import numpy as np


def fir_taps(n_fir: int) -> np.ndarray:
    """
    Return the 2 n_fir + 1 taps h(n), n = -n_fir..n_fir, of eq. 10 normalised to sum 1.

    Eq. 10 prints h(n) = (4 N_fir / pi) cos(n pi / (2 N_fir)), whose DC gain is about
    (4 N_fir / pi)^2; the coarse reference must pass a constant unchanged, so the taps are the
    same cosine window scaled to unit sum (about pi / (4 N_fir) cos(...)). Symmetric, hence
    zero phase: a ramp passes unchanged.
    """
    if isinstance(n_fir, bool) or not isinstance(n_fir, (int, np.integer)) or n_fir < 1:
        raise ValueError(f'n_fir must be an integer >= 1, got {n_fir!r}')
    n = np.arange(-n_fir, n_fir + 1, dtype=float)
    h = np.cos(n * np.pi / (2.0 * n_fir))
    h = 0.5 * (h + h[::-1])          # exactly symmetric
    return h / h.sum()


def filter_at(ref: np.ndarray, taps: np.ndarray, centre: int) -> np.ndarray:
    """
    Return ys_bar at fine tick `centre`: sum over n of h(n) ref(centre - n) (eq. 10).

    ref is indexed by fine tick along axis 0 (shape (n,) or (n, k)); the window
    centre - n_fir .. centre + n_fir must lie inside it (the filter is non-causal: ref must be
    known n_fir ticks ahead of ys_bar).
    """
    n_fir = (taps.shape[0] - 1) // 2
    lo, hi = centre - n_fir, centre + n_fir + 1
    if lo < 0 or hi > ref.shape[0]:
        raise ValueError(f'window {lo}..{hi - 1} is outside ref (0..{ref.shape[0] - 1})')
    # h is symmetric, so h(n) ref(c - n) summed over n equals h . ref[c - n_fir .. c + n_fir].
    return taps @ ref[lo:hi]


def filter_valid(ref: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """Return ys_bar at every tick whose whole window lies inside ref (len(ref) - 2 n_fir)."""
    ref = np.asarray(ref, dtype=float)
    if ref.ndim == 1:
        return np.convolve(ref, taps, mode='valid')
    return np.stack([np.convolve(ref[:, j], taps, mode='valid') for j in range(ref.shape[1])],
                    axis=1)
