"""``track``: each parameter's trajectory over a run, with a confidence band, without an assumed
shape of the change (the method: :mod:`pilotsim.track`)."""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from pilotsim import defaults
from pilotsim.effects import build_model
from pilotsim.errors import PilotsimError
from pilotsim.identify import Problem, identify, one_blas_thread
from pilotsim.models import PilotModel
from pilotsim.plant import plant_of
from pilotsim.records import DataRecord
from pilotsim.track import jumps, kalman
from pilotsim.track.linearized import Basis, basis, block_moments
from pilotsim.track.noise import NoiseModel, fit_noise
from pilotsim.track.result import JumpRecord, ParameterTrace, TrackResult

BLOCK = 0.2  # s: the filter's time step (parameters are constant within a block)
PRIOR_SECONDS = 0.2  # the start's spread: the time-invariant estimate as certain as one block of data make it
RHO_RANGE = (1e-2, 1e3)  # the common search: a random walk of rho standard errors over the window
Q_RANGE = (1e-4, 1e4)  # each parameter's: sqrt(q T) between these multiples of its standard error
R_FLOOR = 1e-12  # the smallest measurement noise, as a share of var(u)
NW_LAG = 2.0  # s: the Newey-West lag of the band's sandwich factor (as identify's robust errors)
Progress = Callable[[str], None]


def _parameters(model: PilotModel, names: Sequence[str] | None) -> list[str]:
    if not model.parameters:
        raise PilotsimError(f"model {model.name!r} has no parameters to track")
    if not model.is_linear:
        raise PilotsimError(f"tracking needs a linear model; {model.name!r} has a drift or an output nonlinearity")
    if not names:
        return list(model.names)
    out: list[str] = []
    for raw in names:
        name = str(raw).strip()
        if name not in model.index:
            raise PilotsimError(f"track {name}: model {model.name!r} has no parameter {name!r} "
                                f"(it has {', '.join(model.names)})")
        if name in out:
            raise PilotsimError(f"track {name}: named twice")
        out.append(name)
    return [n for n in model.names if n in out]  # in the model's order


def _sandwich_factor(B: Basis, W: np.ndarray, theta0: np.ndarray, r: float, fs: float) -> np.ndarray:
    """Per parameter, sqrt(sandwich / model variance) of the whitened time-invariant fit: what the
    noise model leaves of the residual's colour (Newey-West, ``NW_LAG`` s)."""
    c, C = B.coefficients(theta0)
    J = W[:, :-1] @ C
    e = W[:, -1] - W[:, :-1] @ c
    n = e.size
    bread = np.linalg.inv(J.T @ J)
    lags = min(int(round(NW_LAG * fs)), n - 1)
    meat = (J * e[:, None]).T @ (J * e[:, None])
    for lag in range(1, lags + 1):
        w = 1 - lag / (lags + 1)
        G = (J[lag:] * e[lag:, None]).T @ (J[:-lag] * e[:-lag, None])
        meat += w * (G + G.T)
    robust = np.diag(bread @ meat @ bread)
    model = r * np.diag(bread)
    return np.sqrt(np.maximum(robust, 0) / model)


@one_blas_thread()
def track(record: DataRecord, model: str | PilotModel = defaults.MODEL, *, parameters: Sequence[str] | None = None,
          window: float | None = None, block: float = BLOCK, controlled_element: str | None = None,
          stick_gain: float | None = None, baseline: bool = True, max_jumps: int = jumps.MAX_JUMPS,
          file: str = "",
          progress: Progress | None = None) -> TrackResult:
    """Track ``parameters`` (default: all of the model's) of a linear ``model`` over ``record``'s
    measurement window (the method: :mod:`pilotsim.track`). Returns the smoothed trajectory (every
    block's estimate from the whole record) and the filtered one (from the data up to that block),
    each with its standard deviation; where ``baseline``, also the recursive-ARX baseline
    (:mod:`pilotsim.track.arx`). ``max_jumps``: sudden changes looked for (:mod:`pilotsim.track.jumps`;
    0: a Gaussian random walk only). Nothing of the record's metadata but its plant is read."""
    t_start = time.perf_counter()
    if not block > 0:
        raise PilotsimError(f"block must be positive (seconds), got {block:g}")
    plant = plant_of(record.metadata, controlled_element, stick_gain)
    pm = build_model(model, controlled_element=plant.element, stick_gain=plant.stick_gain, record=record)
    names = _parameters(pm, parameters)
    if progress:
        progress("fitting the time-invariant model (the start)")
    fit = identify(record, pm, window=window, controlled_element=plant.expression, stick_gain=plant.stick_gain)
    problem = Problem(record, pm, window)
    theta_full = pm.vector(fit.estimates, check_bounds=False)
    B = basis(problem, theta_full, names)
    theta0 = B.reference.copy()
    noise = fit_noise(B.signals[:, -1] - B.predict(theta0), problem.fs)
    W = noise.whiten(B.signals)
    L = max(int(round(block * problem.fs)), 1)
    moments = block_moments(W, L)
    K = moments.shape[0]
    if K < 10:
        raise PilotsimError(f"the window holds {K} blocks of {L / problem.fs:g} s: too short to track (at least 10)")
    dt = L / problem.fs
    T = K * dt
    r = max(noise.variance, R_FLOOR * problem.u_var)  # a noise-free record: its rounding, not zero
    lin = kalman.linearise(B, moments, L, np.repeat(theta0[None], K, axis=0))
    try:
        cov = np.linalg.inv(lin.hth.sum(axis=0) / r)
    except np.linalg.LinAlgError:
        raise PilotsimError("the tracked parameters are not identifiable from this record (singular information); "
                            "track fewer of them") from None
    var = np.diag(cov)
    if not np.all(var > 0):
        raise PilotsimError("the tracked parameters are not identifiable from this record; track fewer of them")
    P0 = cov * (T / PRIOR_SECONDS)
    if progress:
        progress("choosing the process noise by maximum likelihood")
    evaluations = 0

    def nll_common(log_rho: float) -> float:
        nonlocal evaluations
        evaluations += 1
        q = np.exp(2 * log_rho) * var / T
        return -kalman.run(lin, theta0, P0, q, r, dt, smooth=False).loglik

    common = minimize_scalar(nll_common, bounds=tuple(np.log(RHO_RANGE)), method="bounded",
                             options={"xatol": 0.3})  # a start for the per-parameter search
    q = np.exp(2 * float(common.x)) * var / T
    bounds = list(zip(np.log(Q_RANGE[0] ** 2 * var / T), np.log(Q_RANGE[1] ** 2 * var / T)))
    q = np.clip(q, np.exp([b[0] for b in bounds]), np.exp([b[1] for b in bounds]))

    extra = np.zeros((K, len(names)))  # the jumps' variances per step (pilotsim.track.jumps)

    def nll(log_q: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal evaluations
        evaluations += 1
        qq = np.exp(log_q)
        res = kalman.run(lin, theta0, P0, qq[None] + extra / dt, r, dt)
        return -res.loglik, -kalman.gradient_log_q(res, qq, dt, extra if found else None)

    def choose_q(start: np.ndarray, iterations: int) -> np.ndarray:
        # the log-likelihood to 0.01 (its differences of interest are of order 1)
        opt = minimize(nll, np.log(start), jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": iterations, "ftol": 0.01 / max(abs(res0), 1.0), "gtol": 1e-3})
        return np.exp(opt.x)

    found: list[jumps.Jump] = []
    if max_jumps:  # sudden changes first, against constant parameters (pilotsim.track.jumps)
        if progress:
            progress("looking for sudden changes")
        span = np.array([pm.upper[pm.index[n]] - pm.lower[pm.index[n]] for n in names])
        limit = jumps.threshold(K - 1, len(names))
        q_flat = np.exp([b[0] for b in bounds])
        for _ in range(max_jumps):
            evaluations += 1
            res = kalman.run(lin, theta0, P0, q_flat[None] + extra / dt, r, dt)
            jump = jumps.best_jump(res, lin, q_flat * dt + extra, r, span)
            if jump is None or jump.lr <= limit:
                break
            extra[jump.k] += jump.variances
            found.append(jump)
    res0 = float(common.fun)
    q = choose_q(q, 50)  # then the walk's variance per parameter, the jumps held
    res = kalman.run(lin, theta0, P0, q[None] + extra / dt, r, dt)
    assert res.m_smooth is not None
    lin = kalman.linearise(B, moments, L, res.m_smooth)  # the iterated extended smoother
    q = choose_q(q, 20)
    res = kalman.run(lin, theta0, P0, q[None] + extra / dt, r, dt)
    ti = kalman.run(lin, theta0, P0, np.exp([b[0] for b in bounds]), r, dt, smooth=False).loglik
    factor = _sandwich_factor(B, W, theta0, r, problem.fs)
    assert res.m_smooth is not None and res.P_smooth is not None
    t0 = float(record.t[0]) + (problem.start + noise.order) / problem.fs
    t = t0 + (np.arange(K) + 0.5) * dt

    def traces(m: np.ndarray, P: np.ndarray) -> dict[str, ParameterTrace]:
        sd = np.sqrt(np.maximum(np.einsum("kii->ki", P), 0)) * factor
        return {n: ParameterTrace(value=m[:, i].tolist(), std=sd[:, i].tolist()) for i, n in enumerate(names)}

    arx = None
    if baseline:
        from pilotsim.track.arx import rls_arx

        if progress:
            progress("the recursive-ARX baseline")
        arx = rls_arx(record, pm, fit.estimates, window=window, block=dt)
    return TrackResult(
        file=file, model=pm.name, parameters=names, t=t.tolist(), block=dt,
        smoothed=traces(res.m_smooth, res.P_smooth), filtered=traces(res.m_filt, res.P_filt),
        process_noise={n: float(v) for n, v in zip(names, q)},
        jumps=[JumpRecord(parameter=names[i], t=float(t[j.k] - dt / 2), std=float(np.sqrt(v)), lr=j.lr)
               for j in found for i, v in enumerate(j.variances) if v > 0], jump_threshold=float(jumps.threshold(K - 1, len(names))),
        walk_per_window={n: float(np.sqrt(v * T / s2)) for n, v, s2 in zip(names, q, var)},
        band_factor={n: float(v) for n, v in zip(names, factor)},
        noise_order=noise.order, noise_variance=float(r), loglik=res.loglik, loglik_constant=float(ti),
        evaluations=evaluations, start=fit, baseline=arx, seconds=time.perf_counter() - t_start,
        controlled_element=plant.expression, stick_gain=plant.stick_gain)


__all__ = ["BLOCK", "NoiseModel", "track"]
