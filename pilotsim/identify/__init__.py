"""Maximum-likelihood (output-error) identification of pilot-model parameters.

``identify(record, model)`` fits with the default ``fast`` estimator; ``estimator="paper"`` runs
the protocol of Pool et al. 2011 (genetic algorithm, then Gauss-Newton). See ``problem`` for the
cost and the handling of initial conditions.
"""

from __future__ import annotations

import time

import numpy as np

from pilotsim.errors import PilotsimError
from pilotsim.identify.blas import one_blas_thread
from pilotsim.identify.problem import Problem, check_excitation
from pilotsim.models import PilotModel, get_model
from pilotsim.records import DataRecord, FitResult

ESTIMATORS = ("fast", "paper")


def identify(record: DataRecord, model: PilotModel | str = "pool2011", estimator: str = "fast",
             window: float | None = None, seed: int = 0, initial: str = "auto") -> FitResult:
    """Fit ``model`` to ``record`` over its measurement window; returns a validated FitResult."""
    if isinstance(model, str):
        model = get_model(model)
    if estimator not in ESTIMATORS:
        raise PilotsimError(f"unknown estimator {estimator!r} (use {' or '.join(ESTIMATORS)})")
    problem = Problem(record, model, window, initial)
    # the estimator's modules are imported before the clock starts: ``seconds`` is the fit alone
    if estimator == "fast":
        from pilotsim.identify.fast import fit_fast as fit
    else:
        from pilotsim.identify.genetic import fit_paper as fit
    with one_blas_thread():  # small matrices: BLAS threads cost more than they give (identify.blas)
        t0 = time.perf_counter()
        theta, converged = fit(problem, seed)
        seconds = time.perf_counter() - t0
        return result_for(problem, theta, estimator, converged, seconds)


def result_for(problem: Problem, theta: np.ndarray, estimator: str, converged: bool, seconds: float) -> FitResult:
    model = problem.model
    jac, r = problem.jacobian(theta), problem.residuals(theta)  # once, for all the statistics below
    se, _ = problem.standard_errors(theta, jac=jac, r=r)
    robust = problem.robust_standard_errors(theta, jac=jac, r=r)
    cost = float(np.mean(r * r))
    vaf = 100.0 * (1.0 - float(np.var(r)) / problem.u_var)
    return FitResult(
        model=model.name, estimator=estimator, estimates=model.as_dict(theta),
        std_errors={n: float(v) for n, v in zip(model.names, se)},
        std_errors_robust={n: float(v) for n, v in zip(model.names, robust)}, cost=cost, vaf=vaf,
        bic=problem.bic(cost, len(model.names)), n_samples=problem.nw, fs=problem.fs, window=problem.window,
        initial=problem.initial, converged=converged, n_evaluations=problem.n_evaluations, seconds=seconds,
        within_bounds=bool(np.all((theta >= model.lower) & (theta <= model.upper))))


def evaluate(record: DataRecord, fit: FitResult, window: float | None = None, initial: str = "auto") -> dict:
    """The fitted model on another record, without refitting: its VAF and cost there."""
    model = get_model(fit.model)
    problem = Problem(record, model, window, initial)
    theta = model.vector(fit.estimates, check_bounds=False)
    return {"vaf": problem.vaf(theta), "cost": float(problem.cost(theta)), "n_samples": problem.nw}


def identify_file(path, model: str = "pool2011", estimator: str = "fast", window: float | None = None,
                  group: str | None = None, validate=None, validate_group: str | None = None, seed: int = 0,
                  initial: str = "auto") -> dict:
    """Load ``path``, fit, optionally validate on a second file; a JSON-ready dict (the CLI's row)."""
    from pilotsim.io import read_record

    record = read_record(path, group=group)
    pm = get_model(model) if isinstance(model, str) else model
    other = read_record(validate, group=validate_group) if validate is not None else None
    for rec, name in ((record, path), (other, validate)):  # both before the fit, each by its file's name
        if rec is not None and all(rec.has(k) for k in pm.inputs + ["u"]):  # else the missing signals are named
            check_excitation(rec, pm.inputs, window if rec is record else None, str(name))
    fit = identify(record, pm, estimator, window, seed, initial)
    row = {"file": str(path), **fit.model_dump()}
    if other is not None:
        row["validation"] = {"file": str(validate), **evaluate(other, fit, None, initial)}
    return row


__all__ = ["ESTIMATORS", "Problem", "check_excitation", "evaluate", "identify", "identify_file"]
