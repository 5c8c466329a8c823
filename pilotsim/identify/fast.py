"""The default estimator: separable screening, then bounded Gauss-Newton (trust-region) refinement.

1. Screening by variable projection (no point of it is the model's nominal one, so simulated
   data whose truth is the nominal point give the search no head start). Gains, and gain x lead products, enter u_hat linearly: for
   fixed delays, lags and neuromuscular parameters the best gains are a linear least-squares
   solution. A scrambled Sobol set of those nonlinear parameters (plus the model's nominal point)
   is ranked by the cost with its best gains, so the search is over 4 dimensions (pool2011), not 7.
2. Local search: the best few screened points, mapped back to the model's parameters and put
   inside the bounds, are improved together by a batched Levenberg-Marquardt with the analytic
   Jacobian from the frequency-response derivatives (steps projected onto the bounds).
3. Steps 1 and 2 run on the problem decimated 8 times (the signals low-passed, so the cost keeps
   its structure below 39 rad/s at 100 Hz, twice the highest neuromuscular frequency allowed); the
   lowest coarse point is then solved to convergence on the full problem, whose cost is the one
   reported (``solve``: Levenberg-Marquardt with an active set for the bounds; ``refine``, scipy's
   trust-region reflective solver, reaches the same optimum more slowly and is kept for callers
   that want scipy's result object).
"""

from __future__ import annotations

import logging

import numpy as np

from pilotsim.errors import PilotsimError
from pilotsim.identify.problem import Problem
from pilotsim.identify.sobol import scale, sobol_points

_log = logging.getLogger(__name__)

N_SCREEN = 64  # Sobol points of the nonlinear parameters
N_REFINE = 8  # screened points given a local solve on the coarse problem
SHORT_NFEV = 12  # iterations of that solve; the best is then solved to convergence on the full problem
DECIMATE = 8  # screening and first solves at fs/8 (12.5 Hz for 100 Hz data: Nyquist 39 rad/s)


def _basis_layout(model):
    """(channel, coefficient parameter names) and the indices of the nonlinear parameters."""
    linear = set()
    layout = []
    for ch in model.channels:
        names = [ch.gain] + ([ch.lead] if ch.lead else [])
        linear.update(names)
        layout.append((ch, names))
    nonlinear = [i for i, n in enumerate(model.names) if n not in linear]
    return layout, nonlinear


def _basis(problem: Problem, theta: np.ndarray, layout) -> np.ndarray:
    """The window responses of each linear coefficient's basis function: shape (P, N, q)."""
    model = problem.model
    s = 1j * problem.omega
    base_theta = theta.copy()
    for ch, names in layout:
        base_theta[..., model.index[ch.gain]] = 1.0
        if ch.lead:
            base_theta[..., model.index[ch.lead]] = 0.0
    hnm, _, _ = model._nm(s, base_theta)
    spectra = []
    for ch, names in layout:
        b = model._channel(ch, s, base_theta) * hnm * problem.spectra[ch.input]
        spectra.append(b)
        if ch.lead:
            spectra.append(b * s)
    stacked = np.stack(spectra, axis=-2)  # (P, q, m)
    problem.count_evaluations(theta.shape[0] * stacked.shape[-2])
    return np.swapaxes(problem._to_time(stacked), -1, -2)


def _coefficients_to_theta(model, theta, coef, layout) -> np.ndarray:
    out = theta.copy()
    j = 0
    for ch, names in layout:
        k = coef[j] * ch.sign
        out[model.index[ch.gain]] = k
        j += 1
        if ch.lead:
            out[model.index[ch.lead]] = coef[j] * ch.sign / k if k != 0 else 0.0
            j += 1
    return out


def screen(problem: Problem, seed: int, n_points: int = N_SCREEN) -> list[tuple[float, np.ndarray]]:
    """(variable-projection cost, full theta inside the bounds) for each screened point, best first."""
    model = problem.model
    layout, nonlinear = _basis_layout(model)
    lo, hi = model.lower, model.upper
    pts = scale(sobol_points(len(nonlinear), n_points, np.random.default_rng(seed)), lo[nonlinear], hi[nonlinear])
    thetas = np.tile(model.nominal, (n_points, 1))  # nominal values only fill the linear slots
    thetas[:, nonlinear] = pts
    found = []
    for i in range(0, thetas.shape[0], 8):
        block = thetas[i:i + 8]
        A = _basis(problem, block, layout)
        for th, a in zip(block, A):
            coef, *_ = np.linalg.lstsq(a, problem.u, rcond=None)
            r = problem.u - a @ coef
            full = np.clip(_coefficients_to_theta(model, th, coef, layout), lo, hi)
            found.append((float(r @ r) / problem.nw, full))
    found.sort(key=lambda item: item[0])
    return found


def refine(problem: Problem, theta0: np.ndarray, max_nfev: int = 100):
    """scipy's trust-region reflective solver from theta0 (a scipy OptimizeResult)."""
    from scipy.optimize import least_squares

    model = problem.model
    lo, hi = model.lower, model.upper
    # least_squares needs strictly feasible starts
    span = hi - lo
    x0 = np.clip(theta0, lo + 1e-6 * span, hi - 1e-6 * span)
    return least_squares(problem.residuals, x0, jac=lambda th: -problem.jacobian(th), bounds=(lo, hi),
                         method="trf", x_scale="jac", ftol=1e-10, xtol=1e-9, gtol=1e-10, max_nfev=max_nfev)


def solve(problem: Problem, theta0: np.ndarray, max_iter: int = 100, ftol: float = 1e-10,
          xtol: float = 1e-9) -> tuple[np.ndarray, bool]:
    """The final local solve on the full problem: Levenberg-Marquardt with the analytic Jacobian,
    bound constraints by an active set (a parameter at a bound whose gradient points outwards is
    held there) and the step projected onto the bounds. Returns (theta, converged).

    Converged: an accepted step lowered the cost by less than ``ftol`` relative or moved theta
    by less than ``xtol`` relative (the tolerances of ``refine``), or no damping could lower the cost any more (a minimum to
    rounding). About half the time of ``refine`` (scipy's trust-region reflective solver, whose
    per-iteration overhead is larger than a Jacobian here) for the same optimum."""
    model = problem.model
    lo, hi = model.lower, model.upper
    theta = np.clip(np.asarray(theta0, float), lo, hi)
    r = problem.residuals(theta)
    cost = float(r @ r)
    p = theta.size
    lam = 1e-5
    fresh = False
    for _ in range(max_iter):
        if not fresh:
            jac = problem.jacobian(theta)
            a = jac.T @ jac
            g = jac.T @ r  # descent direction of the cost is +g (r = u - u_hat)
            fresh = True
        free = ~(((theta <= lo) & (g < 0)) | ((theta >= hi) & (g > 0)))
        step = np.zeros(p)
        af = a[np.ix_(free, free)]
        d = np.diag(af)
        try:
            step[free] = np.linalg.solve(af + np.diag(lam * d + 1e-12 * d.sum()), g[free])
        except np.linalg.LinAlgError:
            return theta, False
        trial = np.clip(theta + step, lo, hi)
        r_new = problem.residuals(trial)
        c_new = float(r_new @ r_new)
        if c_new < cost:
            rel = (cost - c_new) / cost
            moved = np.abs(trial - theta) <= xtol * (np.abs(theta) + xtol)
            theta, r, cost, fresh = trial, r_new, c_new, False
            lam = max(lam / 3, 1e-12)
            if rel < ftol or moved.all():
                return theta, True
        else:
            lam *= 4
            if lam > 1e8:  # no damped step lowers the cost: a minimum, to rounding
                return theta, True
    return theta, False


def batch_levenberg_marquardt(problem: Problem, theta: np.ndarray, iterations: int
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on several starts at once (one batched model evaluation per step), with
    the steps projected onto the bounds; returns (thetas, costs, failed). A search stage, not a
    final solve. A start whose damped normal equations cannot be solved (a singular or non-finite
    Jacobian) is taken out of the search: it keeps its last point, its cost is set to inf and
    ``failed`` marks it; the other starts go on."""
    model = problem.model
    lo, hi = model.lower, model.upper
    theta = np.array(theta, float)
    r = problem.u - problem.predict(theta)
    cost = np.mean(r * r, axis=-1)
    lam = np.full(theta.shape[0], 1e-3)
    eye = np.eye(theta.shape[1])
    failed = ~np.isfinite(cost)
    # J^T J and J^T r of each start, recomputed only where the point moved (a rejected step leaves
    # theta, r and so both unchanged: about 40 % of the Jacobians are saved)
    a_all = np.zeros((theta.shape[0], theta.shape[1], theta.shape[1]))
    g_all = np.zeros(theta.shape)
    stale = np.ones(theta.shape[0], bool)
    for _ in range(iterations):
        live = ~failed
        if not live.any():
            break
        redo = live & stale
        if redo.any():
            jac = problem.jacobian(theta[redo])  # (P, N, p)
            a_all[redo] = np.einsum("pni,pnj->pij", jac, jac)
            g_all[redo] = np.einsum("pni,pn->pi", jac, r[redo])
            stale[redo] = False
        a, g = a_all[live], g_all[live]
        damp = a * eye * lam[live, None, None] + eye * 1e-12 * np.trace(a, axis1=1, axis2=2)[:, None, None]
        ok = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(g).all(axis=1)
        step = np.zeros_like(g)
        try:
            step[ok] = np.linalg.solve(a[ok] + damp[ok], g[ok][..., None])[..., 0]
        except np.linalg.LinAlgError:  # one singular system fails the batch: solve them one by one
            for i in np.flatnonzero(ok):
                try:
                    step[i] = np.linalg.solve(a[i] + damp[i], g[i])
                except np.linalg.LinAlgError:
                    ok[i] = False
        idx = np.flatnonzero(live)
        failed[idx[~ok]] = True
        idx = idx[ok]
        if idx.size == 0:
            break
        trial = np.clip(theta[idx] + step[ok], lo, hi)
        r_new = problem.u - problem.predict(trial)
        c_new = np.mean(r_new * r_new, axis=-1)
        better = c_new < cost[idx]
        b = idx[better]
        theta[b], r[b], cost[b] = trial[better], r_new[better], c_new[better]
        stale[b] = True
        lam[idx] = np.where(better, lam[idx] / 3, lam[idx] * 4)
    cost = np.where(failed, np.inf, cost)
    return theta, cost, failed


def fit_fast(problem: Problem, seed: int = 0) -> tuple[np.ndarray, bool]:
    """Best theta and whether its local solve converged.

    The search runs on the problem decimated by the largest factor up to ``DECIMATE`` that the
    record allows (``Problem.decimation_factor``; 1, the full-rate problem, for a record whose
    length has no such factor, which is slower but not different in kind)."""
    q = problem.decimation_factor(DECIMATE)
    if q != DECIMATE:
        _log.info("fast: the record allows decimation by %d only (not %d); the search runs at fs/%d", q, DECIMATE, q)
    coarse = problem.decimated(q)
    candidates = screen(coarse, seed)
    starts = np.array([theta0 for _, theta0 in candidates[:N_REFINE]])
    thetas, costs, failed = batch_levenberg_marquardt(coarse, starts, SHORT_NFEV)
    if failed.any():
        _log.info("fast: %d of %d starts dropped (singular or non-finite Jacobian)", int(failed.sum()), failed.size)
    if failed.all():
        raise PilotsimError("fast estimator: the model's Jacobian is singular or not finite at every "
                            "screened start (check the data for constant or non-finite signals)")
    return solve(problem, thetas[int(np.argmin(costs))])
