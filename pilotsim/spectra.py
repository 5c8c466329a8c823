"""Fourier magnitudes of forcing functions and their averages over frequency bands (Figs. 5-8).

The bands are the paper's: one around each multisine target frequency, with edges midway between
neighbouring target frequencies, from 0 to 20 rad/s in all. As in the paper (Sec. III.B), what is
averaged over a band is the magnitude |F(j omega)| of the DFT bins in it, not |F|^2.
"""

from __future__ import annotations

import numpy as np

from pilotsim.forcing import ForcingContext


def window_spectrum(signal: np.ndarray, fs: float, window_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(omega rad/s, |F(j omega)| rad s) of the measurement window: the DFT times the sample time."""
    x = np.asarray(signal[-window_samples:], float)
    spec = np.fft.rfft(x) / fs
    omega = 2 * np.pi * np.fft.rfftfreq(window_samples, 1 / fs)
    return omega, np.abs(spec)


def band_edges(centres: np.ndarray, top: float = 20.0) -> np.ndarray:
    c = np.sort(np.asarray(centres, float))
    mids = (c[1:] + c[:-1]) / 2
    return np.concatenate([[0.0], mids, [max(top, c[-1])]])


def band_power(omega: np.ndarray, magnitude: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean |F| over the DFT bins inside each band (excluding DC): the paper's averaged power."""
    out = np.full(len(edges) - 1, np.nan)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        sel = (omega > max(a, 0)) & (omega <= b)
        if np.any(sel):
            out[i] = float(np.mean(magnitude[sel]))
    return out


def analytic_magnitude(ff, omega: np.ndarray, context: ForcingContext) -> np.ndarray | None:
    f = ff.fourier(omega, context)
    return None if f is None else np.abs(f)
