"""The recursive-ARX baseline of ``pilotsim track`` (after van Grootheest et al. 2018): an ARX model
of the pilot fitted by recursive least squares with a forgetting factor, its parameters read as the
pilot model's at every sample.

    A(q) u(t) = sum_inputs B_i(q) in_i(t - n_i) + eps(t),   A(q) = 1 + a_1 q^-1 + a_2 q^-2

at ``FS`` Hz (the record decimated, anti-aliased); A's two roots are the neuromuscular poles
(omega_nm = |s|, zeta_nm = -Re(s) / |s|, s = fs log(z), where they are a complex pair); the delays
n_i are the time-invariant fit's (in samples); each channel without sensor dynamics has the DC gain
B_i(1) / A(1), the pilot model's gain (K_pv: the lead does not change the DC gain). The forgetting
factor is the one of ``MEMORIES`` (its memory 1 / (1 - lambda) samples, in s) with the smallest
one-step prediction error over the window: the estimator's own criterion. Equation error takes the
remnant for white noise filtered by 1/A, which it is not, and this is what biases ARX's
neuromuscular poles (the comparison in docs/time-varying.md).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from scipy.signal import decimate

from pilotsim.models import PilotModel
from pilotsim.records import DataRecord
from pilotsim.track.result import ArxTrack

FS = 25.0  # Hz
MEMORIES = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)  # s
NB = 4  # taps of each input's B polynomial


def _regressors(u: np.ndarray, inputs: list[np.ndarray], delays: list[int]) -> tuple[np.ndarray, int]:
    """The ARX regressors per sample (N, 2 + NB x inputs) and the first sample with a full past."""
    n = u.size
    first = max([2] + [d + NB - 1 for d in delays])
    cols = [-np.roll(u, 1), -np.roll(u, 2)]
    for x, d in zip(inputs, delays):
        cols += [np.roll(x, d + i) for i in range(NB)]
    phi = np.stack(cols, axis=1)
    phi[:first] = 0.0
    return phi, min(first, n)


def _rls(phi: np.ndarray, y: np.ndarray, lam: float, first: int) -> tuple[np.ndarray, np.ndarray]:
    """Recursive least squares with forgetting ``lam``: the estimates after each sample (N, p) and
    the one-step prediction errors (N,)."""
    n, p = phi.shape
    theta = np.zeros(p)
    P = np.eye(p) * 1e4
    out = np.zeros((n, p))
    err = np.zeros(n)
    for k in range(first, n):
        f = phi[k]
        Pf = P @ f
        e = y[k] - f @ theta
        gain = Pf / (lam + f @ Pf)
        theta = theta + gain * e
        P = (P - np.outer(gain, Pf)) / lam
        out[k], err[k] = theta, e
    return out, err


def rls_arx(record: DataRecord, model: PilotModel, estimates: Mapping[str, float], *, window: float | None = None,
            block: float = 0.1) -> ArxTrack:
    """The baseline over ``record`` for ``model`` (its inputs and delays from the time-invariant
    ``estimates``), sampled every ``block`` s over the measurement window."""
    q = max(int(round(record.fs / FS)), 1)
    fs = record.fs / q

    def down(x: np.ndarray) -> np.ndarray:
        return decimate(np.asarray(x, float), q, ftype="fir", zero_phase=True) if q > 1 else np.asarray(x, float)

    inputs = list(dict.fromkeys(ch.input for ch in model.channels))
    delay_of = {ch.input: ch.delay for ch in model.channels}
    delays = [max(int(round(estimates[delay_of[i]] * fs)), 0) for i in inputs]
    u = down(record.signal("u"))
    xs = [down(record.signal(i)) for i in inputs]
    phi, first = _regressors(u, xs, delays)
    start = max(record.n - record.window_samples(window), 0) // q
    best = None
    for memory in MEMORIES:
        lam = float(np.exp(-1.0 / (memory * fs)))
        est, err = _rls(phi, u, lam, first)
        pe = float(np.mean(err[start:] ** 2))
        if best is None or pe < best[0]:
            best = (pe, lam, memory, est)
    assert best is not None
    pe, lam, memory, est = best
    t_all = record.t[0] + np.arange(u.size) / fs
    t_end = float(record.t[0]) + record.n / record.fs
    grid = np.arange(float(t_all[start]) + block / 2, t_end, block)
    idx = np.clip(np.searchsorted(t_all, grid), 0, u.size - 1)
    values: dict[str, list[float | None]] = {}
    a1, a2 = est[idx, 0], est[idx, 1]
    if model.nm is not None:
        disc = a1 * a1 - 4 * a2
        z = (-a1 + np.sqrt(disc.astype(complex))) / 2
        pair = (disc < 0) & (np.abs(z) > 0)
        with np.errstate(divide="ignore", invalid="ignore"):  # real or zero roots: no omega, zeta (nan)
            s = np.log(np.where(pair, z, 1.0)) * fs
            omega = np.where(pair, np.abs(s), np.nan)
            zeta = np.where(pair, -s.real / np.abs(s), np.nan)
        values[model.nm[0]] = [None if not np.isfinite(v) else float(v) for v in omega]
        values[model.nm[1]] = [None if not np.isfinite(v) else float(v) for v in zeta]
    a_dc = 1 + a1 + a2
    for j, name in enumerate(inputs):
        for ch in model.channels:
            if ch.input == name and ch.sensor is None:
                b = est[idx, 2 + NB * j:2 + NB * (j + 1)].sum(axis=1)
                values[ch.gain] = (ch.sign * b / a_dc).tolist()
    return ArxTrack(t=grid.tolist(), values=values, fs=fs, orders={"na": 2, "nb": NB},
                    delays=dict(zip(inputs, delays)), forgetting=lam, memory=memory, prediction_error=pe)
