"""Sudden changes: the random walk of a parameter may take one large step at a block, where the
likelihood says so.

A Gaussian random walk spreads a step over the time its variance allows: its maximum-likelihood
variance for a record with one step is a compromise between that step and the constant stretches on
either side, and the smoothed estimate takes tens of seconds to cross it. So the walk's variance may
also be larger at single blocks: the step into block k of parameter i has the variance
q_i dt + J_ki. The jumps are found greedily, by maximum likelihood like the rest of the process noise, against
constant parameters (every walk at its smallest variance: a sudden change is then the clearest); the
walks' variances q are chosen afterwards with the jumps held (:mod:`pilotsim.track.tracker`):

1. every block k and parameter i is a candidate. Its exact log-likelihood as a function of J comes in
   closed form from one pass: with N(m_k, S_k) the filter's prediction of block k and
   exp(-1/2 theta' L_k theta + eta_k' theta) the likelihood of the data from block k on given theta_k
   (the backward information filter, which does not depend on J),

       loglik(J) = const - 1/2 log det(I + S L_k) + 1/2 b' S (I + L_k S)^-1 b,
       S = S_k + J e_i e_i',   b = eta_k - L_k m_k;

2. each candidate's J is searched on a grid from the walk's own step variance to the square of the
   parameter's range; at the best candidate's block every parameter's J is then chosen by maximum
   likelihood, coordinate-wise (Brent's search, ``SWEEPS`` sweeps), each kept only where twice what
   it adds to the others exceeds :func:`add_threshold` (the chi-square(1) quantile at 1 - 2 x 0.05 /
   parameters: 6.0 for 7): a change of strategy may move several parameters at once, and a single
   one can stand in for another (a jump of the lead T_L for one of K_pv, measured at a
   controlled-element switch);
3. the jump is kept if twice the best single parameter's log-likelihood gain exceeds :func:`threshold`: the
   chi-square(1) quantile at 1 - 2 x 0.05 / (blocks x parameters), a 5 % family-wise level over every
   place a jump could be (a variance at its boundary of zero gains half a chi-square(1) under no
   jump; Bonferroni over the places);
4. the search repeats with the jumps found held, up to ``MAX_JUMPS``.

On records where nothing changes the threshold keeps false jumps at the 5 % family-wise level or
below (measured: benchmarks/validate_track.py, docs/time-varying.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.stats import chi2

from pilotsim.track import kalman

MAX_JUMPS = 4
ALPHA = 0.05  # family-wise false-jump level over every block and parameter
GRID = 24  # values of J per candidate, log-spaced
SWEEPS = 3  # coordinate-wise sweeps over the parameters' variances at a chosen block


@dataclass(frozen=True)
class Jump:
    """A jump into block ``k``: the extra variance of each parameter's step there (``variances``,
    (n,); zero: that parameter does not jump), twice the log-likelihood it gained (``lr``) and twice
    what the best single parameter's jump gained alone (``single``: the test of step 3)."""

    k: int
    variances: np.ndarray
    lr: float
    single: float


def threshold(blocks: int, parameters: int, alpha: float = ALPHA) -> float:
    """What twice a jump's log-likelihood gain must exceed (module text, step 3)."""
    return float(chi2.isf(2 * alpha / (blocks * parameters), 1))


def backward_information(lin: kalman.Linearised, Q: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(L_k, eta_k) for every block: the information form of the likelihood of the data from block k
    on, given theta_k (``Q`` (K, n): the variance of the step into each block)."""
    K, n = lin.g.shape
    L = np.empty((K, n, n))
    eta = np.empty((K, n))
    A = lin.hth / r
    data_eta = (np.einsum("kij,kj->ki", lin.hth, lin.at) + lin.g) / r
    Lk, ek = np.zeros((n, n)), np.zeros(n)
    eye = np.eye(n)
    for k in range(K - 1, -1, -1):
        if k < K - 1:  # through the step into block k + 1
            M = np.linalg.solve(eye + Lk * Q[k + 1], np.column_stack([Lk, ek]))  # (I + L diag(Q))^-1 [L, eta]
            Lk, ek = 0.5 * (M[:, :n] + M[:, :n].T), M[:, n]
        Lk, ek = Lk + A[k], ek + data_eta[k]
        L[k], eta[k] = Lk, ek
    return L, eta


def log_density_term(S: np.ndarray, L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """-1/2 log det(I + S L) + 1/2 b' S (I + L S)^-1 b, batched over leading axes: the part of
    log integral N(theta; m, S) exp(-1/2 theta' L theta + eta' theta) d theta that depends on S
    (b = eta - L m)."""
    n = S.shape[-1]
    eye = np.eye(n)
    _, logdet = np.linalg.slogdet(eye + S @ L)
    x = np.linalg.solve(eye + L @ S, b[..., None])[..., 0]
    return -0.5 * logdet + 0.5 * np.einsum("...i,...ij,...j->...", b, S, x)


def best_jump(result: kalman.Pass, lin: kalman.Linearised, Q: np.ndarray, r: float,
              span: np.ndarray) -> Jump | None:
    """The jump with the largest log-likelihood gain over the pass ``result`` (run with the step
    variances ``Q`` (K, n)); ``span`` (n,) bounds each J at span_i^2 (module text, steps 1-2)."""
    L, eta = backward_information(lin, Q, r)
    K, n = Q.shape
    S, m = result.P_pred[1:], result.m_pred[1:]
    Lk, b = L[1:], eta[1:] - np.einsum("kij,kj->ki", L[1:], m)
    base = log_density_term(S, Lk, b)  # (K - 1,)
    best: tuple[float, int, int] | None = None
    for i in range(n):
        lo = np.log(np.maximum(np.min(Q[1:, i]), 1e-300))
        hi = 2 * np.log(span[i])
        if not hi > lo:
            continue
        grid = np.exp(np.linspace(lo, hi, GRID))
        Sj = np.repeat(S[:, None], GRID, axis=1).copy()  # (K - 1, GRID, n, n)
        Sj[:, :, i, i] += grid[None, :]
        g = log_density_term(Sj, Lk[:, None], b[:, None]) - base[:, None]
        at, step = np.unravel_index(int(np.argmax(g)), g.shape)
        if best is None or g[at, step] > best[0]:
            best = (float(g[at, step]), i, int(at))
    if best is None or best[0] <= 0:
        return None
    _, first, k = best
    # the block is chosen; every parameter's variance there by maximum likelihood, coordinate-wise (a change
    # of strategy may move several parameters at once, and a single one can stand in for another); each
    # is kept only where it adds significantly to the others (``add_threshold``)
    J = np.zeros(n)
    extra_limit = add_threshold(n)

    def gain(values: np.ndarray) -> float:
        return float(log_density_term(S[k] + np.diag(values), Lk[k], b[k]) - base[k])

    def best_value(i: int) -> float:
        lo, hi = np.log(np.maximum(np.min(Q[1:, i]), 1e-300)), 2 * np.log(span[i])
        if not hi > lo:
            return 0.0

        def neg(log_j: float) -> float:
            trial = J.copy()
            trial[i] = np.exp(log_j)
            return -gain(trial)

        return float(np.exp(minimize_scalar(neg, bounds=(lo, hi), method="bounded", options={"xatol": 0.02}).x))

    J[first] = best_value(first)
    single = 2 * gain(J)
    for _ in range(SWEEPS):
        for i in range(n):
            without = J.copy()
            without[i] = 0.0
            J[i] = best_value(i)
            if 2 * (gain(J) - gain(without)) <= extra_limit:
                J[i] = 0.0
    if not np.any(J > 0):  # every parameter's share fell below the bar: the best single one stands alone
        J[first] = best_value(first)
    return Jump(k + 1, J, 2 * gain(J), single)


def add_threshold(parameters: int, alpha: float = ALPHA) -> float:
    """What twice the gain of one more parameter's jump at a chosen block must exceed: the chi-square(1)
    quantile at 1 - 2 alpha / parameters (Bonferroni over the parameters at that block)."""
    return float(chi2.isf(2 * alpha / parameters, 1))
