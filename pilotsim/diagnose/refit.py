"""The fits of a diagnosis: the base model's, and each candidate's refit as an extended model with
its added parameters searched over their whole range; and how much better a refit fits.

The searches themselves are :mod:`pilotsim.identify`'s (:func:`~pilotsim.identify.global_fit`,
:func:`~pilotsim.identify.multistart`, :func:`~pilotsim.identify.newton_solve`, on a problem that
differentiates a non-LTI extension by the chain rule, :mod:`pilotsim.identify.chain`); this module
says where they start.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from pilotsim.effects import safe_call
from pilotsim.errors import PilotsimError, PluginFailure
from pilotsim.hookspecs import Effect, EffectContext
from pilotsim.identify import Problem, global_fit, local_solve, multistart, newton_solve, result_for
from pilotsim.models import PilotModel
from pilotsim.plant import Plant
from pilotsim.records import DataRecord, FitResult

N_STARTS = 16  # scrambled Sobol starts of an added effect's parameters over their whole range


@dataclass(frozen=True)
class FitSetup:
    """What every fit of one diagnosis shares: the record, the measurement window (None: the
    record's), the initial conditions (``auto``, ``zero``, ``periodic``), the seed of the searches
    and the plant (written into each :class:`~pilotsim.records.FitResult`)."""

    record: DataRecord
    window: float | None
    initial: str
    seed: int
    plant: Plant


@dataclass(frozen=True)
class ModelFit:
    """One fitted model of a diagnosis: the model, its problem (the record over the window), the
    parameter vector ``theta``, the :class:`~pilotsim.records.FitResult` and the number of starts
    its search was given (0: the fast estimator's global search alone)."""

    model: PilotModel
    problem: Problem
    theta: np.ndarray
    result: FitResult
    starts: int = 0

    @property
    def cost(self) -> float:
        """The fit's cost (mean squared output error over the window)."""
        return self.result.cost

    @property
    def converged(self) -> bool:
        """Whether the fit's final solve converged."""
        return self.result.converged


@dataclass(frozen=True)
class RefitScore:
    """How much better a refit fits than the model it extends: the likelihood ratio
    ``lr`` = N log(J_base / J_extended), the BIC improvement ``bic_gain`` = lr - k log N (k added
    parameters), and the fitted values of the added ``parameters``."""

    lr: float
    bic_gain: float
    parameters: dict[str, float]


def _model_fit(problem: Problem, theta: np.ndarray, converged: bool, t0: float, setup: FitSetup,
               starts: int = 0) -> ModelFit:
    """The fit of ``theta`` on ``problem``, its FitResult recording the plant and the time since ``t0``."""
    res = result_for(problem, theta, "fast", converged, time.perf_counter() - t0,
                     controlled_element=setup.plant.expression, stick_gain=setup.plant.stick_gain)
    return ModelFit(problem.model, problem, theta, res, starts)


def fit_base(model: PilotModel, setup: FitSetup) -> ModelFit:
    """``model`` fitted by the fast estimator's global search (linear time-invariant models: a
    diagnosis starts from one; the effects it adds may be nonlinear)."""
    t0 = time.perf_counter()
    problem = Problem(setup.record, model, setup.window, setup.initial)
    if problem.evaluator is None:
        raise PilotsimError(f"the base model must be linear and time-invariant; {model.name!r} has a gain "
                            "drift or an output nonlinearity (diagnose can add those as effects)")
    found = global_fit(problem, setup.seed)
    return _model_fit(problem, found.theta, found.converged, t0, setup)


def effect_starts(base: ModelFit, extended: PilotModel, effect: Effect, context: EffectContext, seed: int,
                  n: int = N_STARTS) -> np.ndarray:
    """Starts for a refit: the base fit's values, the added parameters at scrambled Sobol points
    spread over their whole range (neither the simulation defaults nor the neutral values), after
    them the effect's own starts where it names any (optional ``starts(context)``, a list of
    dicts of its parameters, as its probes: a grid where the cost is far from quadratic), and
    last one start with the effect switched off. Calls into the effect go through
    :func:`pilotsim.effects.safe_call` (a failure is a :class:`~pilotsim.errors.PluginFailure`)."""
    params = safe_call(effect, "parameters", context)
    idx = [extended.index[p.name] for p in params]
    lo, hi = extended.lower[idx], extended.upper[idx]
    pts = qmc.scale(qmc.Sobol(len(idx), scramble=True, seed=np.random.default_rng(seed)).random(n), lo, hi)
    own = [dict(p) for p in safe_call(effect, "starts", context)] if hasattr(effect, "starts") else []
    th = extended.nominal.copy()
    for k, v in base.model.as_dict(base.theta).items():
        th[extended.index[k]] = v
    out = np.tile(th, (n + len(own) + 1, 1))
    out[:n, idx] = pts
    for j, start in enumerate(own):
        for k, v in start.items():
            if k not in extended.index:
                raise PluginFailure(f"effect {effect.name!r}: its start names {k!r}, not a parameter of "
                                    f"{extended.name!r}", effect.name, "effect")
            out[n + j, extended.index[k]] = v
    # and one start with the effect switched off where "off" is not a simulation default (a gain
    # of 0, a lead of 0, a limit at its upper bound); the others (omega_ff, tau_ff, tau_m) from
    # the first Sobol point: from there a descent cannot end above the base fit
    neutral = safe_call(effect, "neutral", context)
    for j, p in enumerate(params):
        off = neutral.get(p.name)
        out[-1, idx[j]] = off if off is not None and not np.isclose(off, p.value) else pts[0, j]
    return np.clip(out, extended.lower, extended.upper)


def refit(base: ModelFit, extended: PilotModel, effect: Effect, context: EffectContext, setup: FitSetup, *,
          global_search: bool = True) -> ModelFit:
    """The extended model fitted with its added parameters searched over their whole range: the
    Sobol starts of :func:`effect_starts` through :func:`pilotsim.identify.multistart` (the start
    with the effect off always among those searched); for an LTI extension the fast estimator's
    global search over all its parameters too (``global_search``). The lowest cost wins; where it
    is above the base fit's (a nested model cannot fit worse), a descent from the start with the
    effect off is tried as well. The winner's convergence is reported."""
    t0 = time.perf_counter()
    # an extension with a drift or a nonlinearity is differentiated by the chain rule through its
    # linear part (pilotsim.identify.chain): the differences' derivatives at a fraction of their cost
    problem = Problem(setup.record, extended, setup.window, setup.initial, jacobian="chain")
    starts = effect_starts(base, extended, effect, context, setup.seed)
    # solved to convergence by the exact-Hessian LM where the extension is not LTI (the
    # trust-region solve of the differences was most of a diagnosis's time); an LTI extension keeps
    # the trust-region solve (its analytic Jacobian is cheap; with the LM, refits that end at the
    # same cost in a flat valley moved a borderline family-wise p of a third step across alpha)
    newton = not extended.is_linear
    best = multistart(problem, starts[:-1], always=starts[-1:], newton=newton)
    if global_search and extended.is_linear:
        found = global_fit(problem, setup.seed)
        if found.cost < best.cost:
            best = found
    theta, conv = best.theta, best.converged
    if best.cost > base.cost:  # ended above the model it extends: descend from the start with the effect off
        off = (newton_solve if newton else local_solve)(problem, starts[-1])
        if off.cost < best.cost:
            theta, conv = off.theta, off.converged
    return _model_fit(problem, theta, conv, t0, setup, len(starts))


def refit_score(base: ModelFit, extended: ModelFit, k: int) -> RefitScore:
    """How much better ``extended`` (``k`` parameters more) fits than ``base``, on the same data."""
    n = base.problem.nw
    lr = max(n * math.log(base.cost / extended.cost), 0.0) if extended.cost > 0 else math.inf
    added = {p: v for p, v in extended.model.as_dict(extended.theta).items() if p not in base.model.names}
    return RefitScore(lr=lr, bic_gain=lr - k * math.log(n), parameters=added)


__all__ = ["FitSetup", "ModelFit", "N_STARTS", "RefitScore", "effect_starts", "fit_base", "refit", "refit_score"]
