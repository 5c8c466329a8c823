"""The tracker's state-space model, its Kalman filter and smoother, and the maximum-likelihood
choice of its process noise.

The state is the tracked parameters theta_k over blocks of samples k = 0 ... K-1 (each ``dt``
seconds long); each parameter is a random walk,

    theta_k = theta_{k-1} + w_k,   w_k ~ N(0, diag(q) dt),

and the block's whitened samples are the model's output at theta_k plus white noise of variance
``r`` (:mod:`pilotsim.track.linearized`, :mod:`pilotsim.track.noise`). The model is linearised per
block at a given trajectory ``at`` (the gains enter bilinearly with the dynamics: at the previous
pass's smoothed states this is the iterated extended smoother), so that each pass is an exact
linear-Gaussian filter, and everything it needs of a block's samples is that block's moment matrix
B^T B, whatever the block's length: with c, C the coefficients at ``at_k``
(:meth:`~pilotsim.track.linearized.Basis.coefficients`) and d = theta - at_k,

    H'H = C' M_BB C,   H'v(theta) = g - H'H d,   g = C' (M_Bu - M_BB c),
    v'v(theta) = e0 - 2 g'd + d' H'H d,   e0 = M_uu - 2 c' M_Bu + c' M_BB c,
    P+ = (P-^-1 + H'H / r)^-1,   theta+ = theta- + P+ H'v(theta-) / r,

and the block's exact Gaussian log-likelihood (by the matrix determinant lemma)

    -1/2 [L log(2 pi r) + log det P- - log det P+ + (v'v - H'v' P+ H'v / r) / r].

The Rauch-Tung-Striebel smoother gives every block's estimate from the whole record. The gradient
of the log-likelihood in log q_i follows from the smoothed states (Fisher's identity, the
quantities of Shumway and Stoffer's EM):

    d loglik / d log q_i = 1/2 sum_{k >= 1} (E[w_{k,i}^2 | all data] / (q_i dt) - 1),

which a quasi-Newton search uses (:mod:`pilotsim.track.tracker`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv, dposv

from pilotsim.track.linearized import Basis


@dataclass(frozen=True)
class Linearised:
    """Every block's terms of the model linearised at ``at`` (K, n) (module text): ``hth`` (K, n, n),
    ``g`` (K, n), ``e0`` (K,), and ``samples`` per block."""

    at: np.ndarray
    hth: np.ndarray
    g: np.ndarray
    e0: np.ndarray
    samples: int


def linearise(basis: Basis, moments: np.ndarray, samples: int, at: np.ndarray) -> Linearised:
    """The blocks' terms (``moments``: (K, m+1, m+1)) with the model linearised at ``at`` (K, n)."""
    m = basis.n_columns
    cs, Cs = zip(*(basis.coefficients(a) for a in at))
    c, C = np.stack(cs), np.stack(Cs)
    Mbb, Mbu, Muu = moments[:, :m, :m], moments[:, :m, m], moments[:, m, m]
    Mc = np.einsum("kij,kj->ki", Mbb, c)
    hth = np.einsum("kai,kab,kbj->kij", C, Mbb, C)
    g = np.einsum("kai,ka->ki", C, Mbu - Mc)
    e0 = Muu - 2 * np.einsum("ki,ki->k", c, Mbu) + np.einsum("ki,ki->k", c, Mc)
    return Linearised(np.asarray(at, float), hth, g, e0, samples)


@dataclass(frozen=True)
class Pass:
    """One filter and smoother pass: the filtered (``m_filt``, ``P_filt``), predicted and smoothed
    (``m_smooth``, ``P_smooth``) states per block, the smoother gains, the log-likelihood."""

    m_filt: np.ndarray
    P_filt: np.ndarray
    m_pred: np.ndarray
    P_pred: np.ndarray
    m_smooth: np.ndarray | None
    P_smooth: np.ndarray | None
    gains: np.ndarray | None
    loglik: float


def run(lin: Linearised, m0: np.ndarray, P0: np.ndarray, q: np.ndarray, r: float, dt: float,
        smooth: bool = True) -> Pass:
    """The filter (and, where ``smooth``, the smoother) over every block, from the prior
    N(m0, P0), with process noise ``q`` per second (n,), or per block (K, n): the variance of the
    step into block k, and measurement noise ``r``."""
    K, n = lin.g.shape
    mf, Pf = np.empty((K, n)), np.empty((K, n, n))
    mp, Pp = np.empty((K, n)), np.empty((K, n, n))
    q = np.asarray(q, float)
    Qs = q[:, :, None] * np.eye(n) * dt if q.ndim == 2 else None
    Qd = np.diag(q * dt) if q.ndim == 1 else None
    m, P = np.array(m0, float), np.array(P0, float)
    loglik = -0.5 * K * lin.samples * np.log(2 * np.pi * r)
    hth_r = lin.hth / r
    eye = np.eye(n)
    for k in range(K):
        if k:
            P = P + (Qd if Qs is None else Qs[k])
        mp[k], Pp[k] = m, P
        d = m - lin.at[k]
        hd = lin.hth[k] @ d
        hv = lin.g[k] - hd
        vv = lin.e0[k] - 2 * (lin.g[k] @ d) + d @ hd
        # one LU of A = I + P H'H / r: P+ = A^-1 P, the step A^-1 P H'v / r, det A = det P- / det P+
        lu, _, X, info = dgesv(eye + P @ hth_r[k], np.column_stack([P, P @ hv]))
        if info:
            raise np.linalg.LinAlgError("singular matrix in the Kalman update")
        Pnew = 0.5 * (X[:, :n] + X[:, :n].T)
        step = X[:, n] / r
        loglik -= 0.5 * (np.sum(np.log(np.abs(np.diagonal(lu)))) + (vv - hv @ step) / r)
        m, P = m + step, Pnew
        mf[k], Pf[k] = m, P
    if not smooth:
        return Pass(mf, Pf, mp, Pp, None, None, None, float(loglik))
    ms, Ps = mf.copy(), Pf.copy()
    G = np.zeros((K, n, n))
    for k in range(K - 2, -1, -1):
        _, x, info = dposv(Pp[k + 1], Pf[k])  # P_p[k+1]^-1 P_f[k] by Cholesky (P_p is positive definite)
        if info:
            raise np.linalg.LinAlgError("the smoother's predicted covariance is not positive definite")
        g = x.T  # P_f[k] P_p[k+1]^-1 (both symmetric)
        G[k] = g
        ms[k] = mf[k] + g @ (ms[k + 1] - mp[k + 1])
        s_k = Pf[k] + g @ (Ps[k + 1] - Pp[k + 1]) @ x
        Ps[k] = 0.5 * (s_k + s_k.T)
    return Pass(mf, Pf, mp, Pp, ms, Ps, G, float(loglik))


def block_increments(result: Pass) -> np.ndarray:
    """E[w_{k,i}^2 | all data] of every step k >= 1 and parameter: (K - 1, n), from a smoothed pass."""
    ms, Ps, G = result.m_smooth, result.P_smooth, result.gains
    assert ms is not None and Ps is not None and G is not None
    d = np.diff(ms, axis=0)
    lag = np.einsum("kij,kij->ki", Ps[1:], G[:-1])  # diag(P_s[k] G[k-1]^T), the lag-one covariance
    diag = np.einsum("kii->ki", Ps)
    return d * d + diag[1:] + diag[:-1] - 2 * lag


def increments(result: Pass) -> np.ndarray:
    """sum_{k >= 1} E[w_k w_k' | all data] on the diagonal: (n,), from a smoothed pass."""
    return block_increments(result).sum(axis=0)


def gradient_log_q(result: Pass, q: np.ndarray, dt: float, jumps: np.ndarray | None = None) -> np.ndarray:
    """d loglik / d log q_i (module text), from a smoothed pass at process noise ``q`` per second; with
    ``jumps`` (K, n), the extra variance of single steps (the pass ran with q dt + jumps[k] into
    block k), the same derivative of q's share: 1/2 sum_k q_i dt (E[w_ki^2] - Q_ki) / Q_ki^2."""
    q = np.asarray(q, float)
    if jumps is None:
        K = result.m_filt.shape[0]
        return 0.5 * (increments(result) / (q * dt) - (K - 1))
    Q = q * dt + jumps[1:]
    return 0.5 * np.sum(q * dt * (block_increments(result) - Q) / (Q * Q), axis=0)
