"""The remnant's colour, so that the tracker's measurement noise is white.

The residual of a pilot model is the remnant: coloured noise (in pilotsim's simulator white noise
through 1/(1 + 0.06 s)^4, in a person something similar), and a Kalman filter that takes it for
white noise trusts every sample as if it were independent, so its bands are too narrow. The
residual of the time-invariant fit is therefore described by an autoregressive model
A(q) r = e, e white, and the measured u and every basis signal are filtered by A(q) before the
filter sees them: generalised least squares in time. A(q) comes from the Levinson-Durbin recursion
on the residual's Welch spectrum floored at ``FLOOR`` of its peak, the order by BIC: where the
remnant is nearly absent (pilotsim's falls as omega^-8 above 17 rad/s) an unfloored whitening
filter would weight those frequencies by up to 1e5 and lean on the model's smallest errors there;
floored, the noise model is conservative above the floor and exact below it, and the filter's
``variance`` is the floored model's (so the filter's bands are right where the information is).
A(q) is short (at most ``MEMORY`` s) next to the time scales on which parameters change, so
filtering the basis signals before multiplying them by slowly varying parameters changes the model
by a negligible amount.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter, welch
from statsmodels.tsa.stattools import levinson_durbin

MEMORY = 0.3  # s: the longest past the AR model uses (30 samples at 100 Hz)
FLOOR = 1e-2  # the noise spectrum is floored at this share of its peak (as diagnose's score weighting)
SEGMENT = 10.0  # s: Welch segments of the residual's spectrum (0.1 Hz resolution)


@dataclass(frozen=True)
class NoiseModel:
    """An AR model of the residual: ``ar`` = [1, a_1 ... a_p] (A(q) r = e), ``variance`` of e."""

    ar: np.ndarray
    variance: float

    @property
    def order(self) -> int:
        """p, the number of past samples the model uses."""
        return len(self.ar) - 1

    def whiten(self, signals: np.ndarray) -> np.ndarray:
        """A(q) applied to ``signals`` (N,) or to each column of (N, m), the first ``order`` samples
        dropped (they lack their past)."""
        out = lfilter(self.ar, [1.0], signals, axis=0)
        return out[self.order:]


def fit_noise(residual: np.ndarray, fs: float, max_order: int | None = None) -> NoiseModel:
    """The AR model of ``residual`` (sampled at ``fs``) whose order (0 ... ``max_order``, default
    ``MEMORY`` s of samples) has the
    smallest BIC, fitted to the residual's spectrum floored at ``FLOOR`` times its peak (module
    text): the autocovariance of that spectrum through the Levinson-Durbin recursion."""
    r = np.asarray(residual, float) - float(np.mean(residual))
    n = r.size
    max_order = int(round(MEMORY * fs)) if max_order is None else max_order
    max_order = max(0, min(max_order, n // 10))
    nper = min(n, int(2 ** np.ceil(np.log2(SEGMENT * fs))))
    _, psd = welch(r, fs=fs, nperseg=nper)
    psd = np.maximum(psd, FLOOR * float(np.max(psd)))
    acov = np.fft.irfft(psd)[:max_order + 1] * fs / 2  # the floored spectrum's autocovariance
    if max_order == 0 or acov[0] <= 0:
        return NoiseModel(np.array([1.0]), float(np.mean(r * r)))
    res = levinson_durbin(acov, nlags=max_order, isacov=True)
    sigma = np.array(res.sigma, float)  # innovation variance of orders 0 ... max_order
    sigma[0] = acov[0]  # (statsmodels leaves order 0 at zero)
    bic = n * np.log(np.maximum(sigma, 1e-300)) + np.arange(sigma.size) * np.log(n)
    p = int(np.argmin(bic))
    ar = np.concatenate([[1.0], -np.asarray(res.phi, float)[1:p + 1, p]]) if p else np.array([1.0])
    return NoiseModel(ar, float(sigma[p]))
