"""``track``: each parameter's trajectory over a run, with a confidence band, without an assumed
shape of the change (the method: :mod:`pilotsim.track`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from pilotsim import defaults
from pilotsim.effects import build_model
from pilotsim.errors import PilotsimError
from pilotsim.identify import Problem, identify, one_blas_thread
from pilotsim.models import PilotModel
from pilotsim.plant import plant_of
from pilotsim.records import DataRecord, FitResult
from pilotsim.track import jumps, kalman
from pilotsim.track.linearized import Basis, basis, block_moments
from pilotsim.track.noise import NoiseModel, fit_noise
from pilotsim.track.result import JumpRecord, ParameterTrace, StepChange, TrackResult

BLOCK = 0.2  # s: the filter's time step (parameters are constant within a block)
PRIOR_SECONDS = 0.2  # the start's spread: the time-invariant estimate as certain as one block of data make it
RHO_RANGE = (1e-2, 1e3)  # the common search: a random walk of rho standard errors over the window
Q_RANGE = (1e-4, 1e4)  # each parameter's: sqrt(q T) between these multiples of its standard error
R_FLOOR = 1e-12  # the smallest measurement noise, as a share of var(u)
RELINEARISE = 8  # at most this many linearisations at the smoothed trajectory
SETTLED = 0.01  # ... until it moves by less than this share of its standard deviation
REBASE = 0.25  # the dynamics' expansion is rebuilt where its centre is this many standard errors off
HALVINGS = 4  # ... with the step to the new centre halved at most this often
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


@dataclass
class Setup:
    """What every filter pass over one record shares: the tracked ``names`` of model ``pm``, the
    time-invariant ``fit`` and its ``problem``, the basis and its whitened signals ``W``, the blocks'
    ``moments`` (``samples`` each, ``dt`` s, ``K`` of them over ``T`` s), the noise model and the
    measurement variance ``r``, the start ``theta0`` with its prior covariance ``P0``, each
    parameter's time-invariant variance ``var``, and the model linearised at ``lin``."""

    names: list[str]
    pm: PilotModel
    fit: FitResult
    problem: Problem
    basis: Basis
    W: np.ndarray
    moments: np.ndarray
    samples: int
    dt: float
    noise: NoiseModel
    r: float
    theta0: np.ndarray
    P0: np.ndarray
    var: np.ndarray
    lin: kalman.Linearised
    evaluations: int = 0

    @property
    def K(self) -> int:
        """Blocks in the window."""
        return self.moments.shape[0]

    @property
    def T(self) -> float:
        """The tracked window, s."""
        return self.K * self.dt

    def run(self, q: np.ndarray, extra: np.ndarray | None = None, smooth: bool = True) -> kalman.Pass:
        """One pass with the walks' variances ``q`` per second and the jumps' ``extra`` step variances."""
        self.evaluations += 1
        qq = np.asarray(q, float) if extra is None else q[None] + extra / self.dt
        return kalman.run(self.lin, self.theta0, self.P0, qq, self.r, self.dt, smooth=smooth)

    def relinearise(self, at: np.ndarray) -> None:
        """The model linearised again, at the trajectory ``at`` (K, n)."""
        self.lin = kalman.linearise(self.basis, self.moments, self.samples, at)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The tracked parameters' (lower, upper) bounds."""
        at = [self.pm.index[n] for n in self.names]
        return self.pm.lower[at], self.pm.upper[at]

    def full(self, values: np.ndarray) -> np.ndarray:
        """The model's whole parameter vector: the start fit's, with the tracked ones at ``values``."""
        full = self.pm.vector(self.fit.estimates, check_bounds=False)
        for name, value in zip(self.names, values):
            full[self.pm.index[name]] = value
        return full

    def whitened_cost(self, values: np.ndarray) -> float:
        """The pilot model's own (not the linearised) whitened mean squared error with the tracked
        parameters constant at ``values``."""
        residual = self.problem.u - self.problem.predict(self.full(values))
        return float(np.mean(self.noise.whiten(residual) ** 2))

    def rebase(self, centre: np.ndarray) -> bool:
        """Build the basis again around ``centre`` (n,), the smoothed trajectory's mean, so that the
        dynamics' first-order expansion is about where the trajectory is (the noise model is kept), if
        that lowers the pilot model's own whitened cost: the step from the current centre is taken
        whole or halved up to ``HALVINGS`` times, inside the parameters' bounds (a Gauss-Newton step
        with a line search). Returns whether it moved; the linearisation is left to
        :meth:`relinearise`."""
        lower, upper = self.bounds
        old = self.basis.reference
        target = np.clip(centre, lower, upper)
        now = self.whitened_cost(old)
        for halving in range(HALVINGS + 1):
            trial = old + (target - old) / 2 ** halving
            if self.whitened_cost(trial) < now:
                break
        else:
            return False
        self.basis = basis(self.problem, self.full(trial), self.names)
        self.W = self.noise.whiten(self.basis.signals)
        self.moments = block_moments(self.W, self.samples)
        return True


def prepare(record: DataRecord, pm: PilotModel, names: list[str], fit: FitResult, window: float | None,
            block: float) -> Setup:
    """The setup of tracking ``names`` of ``pm`` on ``record`` from the time-invariant ``fit``: the
    basis at the fit, the noise model of its residual, the whitened blocks, the prior."""
    problem = Problem(record, pm, window)
    B = basis(problem, pm.vector(fit.estimates, check_bounds=False), names)
    theta0 = B.reference.copy()
    noise = fit_noise(B.signals[:, -1] - B.predict(theta0), problem.fs)
    W = noise.whiten(B.signals)
    L = max(int(round(block * problem.fs)), 1)
    K = W.shape[0] // L
    if K < 10:
        raise PilotsimError(f"the window holds {K} blocks of {L / problem.fs:g} s: too short to track (at least 10)")
    moments = block_moments(W, L)
    dt = L / problem.fs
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
    return Setup(names, pm, fit, problem, B, W, moments, L, dt, noise, r, theta0, cov * (K * dt / PRIOR_SECONDS),
                 var, lin)


@dataclass
class NoiseChoice:
    """The process noise chosen: the walks' variances ``q`` per second, the jumps found and their
    step variances ``extra`` (K, n), and the log-likelihood search's bounds of log q."""

    q: np.ndarray
    extra: np.ndarray
    found: list[jumps.Jump] = field(default_factory=list)
    bounds: list[tuple[float, float]] = field(default_factory=list)


def choose_noise(setup: Setup, max_jumps: int, progress: Progress | None = None) -> NoiseChoice:
    """The process noise by maximum likelihood (the method: :mod:`pilotsim.track`): a common scale
    first, then sudden changes against constant parameters (:mod:`pilotsim.track.jumps`), then
    each walk's variance by L-BFGS-B with the jumps held, and again once the model is linearised at
    the smoothed trajectory (repeated until it settles). ``setup`` is left linearised there."""
    var, T, K, n = setup.var, setup.T, setup.K, len(setup.names)
    if progress:
        progress("choosing the process noise by maximum likelihood")
    common = minimize_scalar(lambda log_rho: -setup.run(np.exp(2 * log_rho) * var / T, smooth=False).loglik,
                             bounds=tuple(np.log(RHO_RANGE)), method="bounded",
                             options={"xatol": 0.3})  # a start for the per-parameter search
    bounds = list(zip(np.log(Q_RANGE[0] ** 2 * var / T), np.log(Q_RANGE[1] ** 2 * var / T)))
    lower = np.exp([b[0] for b in bounds])
    choice = NoiseChoice(np.clip(np.exp(2 * float(common.x)) * var / T, lower, np.exp([b[1] for b in bounds])),
                         np.zeros((K, n)), bounds=bounds)
    scale = max(abs(float(common.fun)), 1.0)

    def nll(log_q: np.ndarray) -> tuple[float, np.ndarray]:
        q = np.exp(log_q)
        res = setup.run(q, choice.extra)
        return -res.loglik, -kalman.gradient_log_q(res, q, setup.dt, choice.extra if choice.found else None)

    def choose_q(iterations: int) -> None:
        # the log-likelihood to 0.01 (its differences of interest are of order 1)
        opt = minimize(nll, np.log(choice.q), jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": iterations, "ftol": 0.01 / scale, "gtol": 1e-3})
        choice.q = np.exp(opt.x)

    if max_jumps:  # sudden changes first, against constant parameters (pilotsim.track.jumps)
        if progress:
            progress("looking for sudden changes")
        lower_bound, upper_bound = setup.bounds
        span = upper_bound - lower_bound
        limit = jumps.threshold(K - 1, n)
        for _ in range(max_jumps):
            res = setup.run(lower, choice.extra)
            jump = jumps.best_jump(res, setup.lin, lower * setup.dt + choice.extra, setup.r, span)
            if jump is None or jump.single <= limit:
                break
            choice.extra[jump.k] += jump.variances
            choice.found.append(jump)
    choose_q(50)  # then the walk's variance per parameter, the jumps held
    dynamic = np.ones(n, bool)
    dynamic[setup.basis.gain_state] = False  # the gains are exact: only the dynamics' expansion moves
    for _ in range(RELINEARISE):  # the iterated extended smoother: linearised at its own trajectory
        res = setup.run(choice.q, choice.extra)
        assert res.m_smooth is not None and res.P_smooth is not None
        sd = np.sqrt(np.einsum("kii->ki", res.P_smooth))
        moved = np.max(np.abs(res.m_smooth - setup.lin.at) / sd)
        centre = res.m_smooth.mean(axis=0)
        off = np.abs(centre - setup.basis.reference)[dynamic] / np.sqrt(setup.var[dynamic])
        # the expansion's centre follows the trajectory's (a first-order model far from it is wrong)
        rebased = bool(off.size and np.max(off) > REBASE) and setup.rebase(centre)
        setup.relinearise(res.m_smooth)
        if moved < SETTLED and not rebased:
            break
    choose_q(20)
    return choice


def jump_record(jump: jumps.Jump, t: np.ndarray, dt: float, names: list[str], m: np.ndarray,
                sd: np.ndarray) -> JumpRecord:
    """A jump as the result gives it: its time and, per parameter that changed, the smoothed values of
    the blocks either side."""
    k = jump.k
    changes = {names[i]: StepChange(before=float(m[k - 1, i]), after=float(m[k, i]), std_before=float(sd[k - 1, i]),
                                    std_after=float(sd[k, i])) for i, v in enumerate(jump.variances) if v > 0}
    return JumpRecord(t=round(float(t[k] - dt / 2), 9), changes=changes, lr=jump.lr, single=jump.single)


def warnings_for(pm: PilotModel, names: list[str], fit: FitResult, smoothed: np.ndarray) -> list[str]:
    """What a reader of a track must know: the start's own warnings, a start at its bounds (its
    dynamics are the expansion's first centre), and a trajectory that leaves a parameter's physical
    bounds (a linearised model outside its range: not evidence of anything)."""
    out = list(fit.warnings)
    if fit.at_bounds:
        out.append(f"the time-invariant start is at its bounds in {', '.join(fit.at_bounds)}: the tracked model "
                   "may not describe these data (try another model or fewer parameters)")
    for i, name in enumerate(names):
        lo, hi = pm.lower[pm.index[name]], pm.upper[pm.index[name]]
        outside = float(np.mean((smoothed[:, i] < lo) | (smoothed[:, i] > hi)))
        if outside > 0:
            out.append(f"{name} leaves its bounds [{lo:g}, {hi:g}] in {100 * outside:.0f} % of the run (smoothed "
                       f"{np.min(smoothed[:, i]):.3g} ... {np.max(smoothed[:, i]):.3g}): there the linearised model "
                       "is outside its range and the values mean nothing; track fewer parameters")
    return out


@one_blas_thread()
def track(record: DataRecord, model: str | PilotModel = defaults.MODEL, *, parameters: Sequence[str] | None = None,
          window: float | None = None, block: float = BLOCK, controlled_element: str | None = None,
          stick_gain: float | None = None, baseline: bool = True, max_jumps: int = jumps.MAX_JUMPS,
          file: str = "", progress: Progress | None = None) -> TrackResult:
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
    setup = prepare(record, pm, names, fit, window, block)
    choice = choose_noise(setup, max_jumps, progress)
    res = setup.run(choice.q, choice.extra)
    constant = setup.run(np.exp([b[0] for b in choice.bounds]), smooth=False).loglik
    assert res.m_smooth is not None and res.P_smooth is not None
    # the sandwich at the trajectory's centre, never narrowing the filter's own band
    factor = np.maximum(_sandwich_factor(setup.basis, setup.W, res.m_smooth.mean(axis=0), setup.r,
                                         setup.problem.fs), 1.0)
    dt, K, problem = setup.dt, setup.K, setup.problem
    t = float(record.t[0]) + (problem.start + setup.noise.order) / problem.fs + (np.arange(K) + 0.5) * dt

    sd_smooth = np.sqrt(np.maximum(np.einsum("kii->ki", res.P_smooth), 0)) * factor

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
        file=file, model=pm.name, parameters=names, t=np.round(t, 9).tolist(), block=dt,
        warnings=warnings_for(pm, names, fit, res.m_smooth),
        smoothed=traces(res.m_smooth, res.P_smooth), filtered=traces(res.m_filt, res.P_filt),
        process_noise={n: float(v) for n, v in zip(names, choice.q)},
        jumps=[jump_record(j, t, dt, names, res.m_smooth, sd_smooth) for j in sorted(choice.found, key=lambda j: j.k)],
        jump_threshold=jumps.threshold(K - 1, len(names)),
        walk_per_window={n: float(np.sqrt(v * setup.T / s2)) for n, v, s2 in zip(names, choice.q, setup.var)},
        band_factor={n: float(v) for n, v in zip(names, factor)},
        noise_order=setup.noise.order, noise_variance=float(setup.r), loglik=res.loglik, loglik_constant=float(constant),
        evaluations=setup.evaluations, start=fit, baseline=arx, seconds=time.perf_counter() - t_start,
        controlled_element=plant.expression, stick_gain=plant.stick_gain)


__all__ = ["BLOCK", "NoiseChoice", "Setup", "choose_noise", "prepare", "track"]
