"""``pilotsim diagnose``: find where a model and measured data disagree, name the missing effect,
add it, and show the gap shrink.

Each step fits the current model, measures the discrepancy (:mod:`pilotsim.diagnose.discrepancy`),
and tests every candidate effect along its signatures (:mod:`pilotsim.diagnose.signature`): score
tests whose null distribution allows for the remnant's colour, for the closed loop (the directions
are computed from the fitted model's remnant-free loop, so they do not carry the remnant that the
measured e and x do), for parameters that exist only with the effect (a supremum over probes,
calibrated by simulation of the joint Gaussian null) and for the number of candidates (min-p
adjustment). When the smallest adjusted p is below ``alpha`` the model misses something, and every
candidate is refitted as an extended model, its parameters kept within physical bounds; the one
with the largest positive BIC improvement (LR - k log N, LR = N log(J_base / J_extended)) is
added, and the loop repeats until nothing is significant or ``max_steps`` is reached. The
false-alarm rate is that of the calibrated test alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pilotsim.diagnose import signature
from pilotsim.diagnose.discrepancy import measure
from pilotsim.effects import EffectContext, discover, get_effect
from pilotsim.errors import PilotsimError
from pilotsim.identify.fast import fit_fast, refine
from pilotsim.identify.problem import Problem
from pilotsim.models import PilotModel, get_model
from pilotsim.plant import parse_controlled_element
from pilotsim.records import DataRecord


@dataclass
class Fit:
    model: PilotModel
    problem: Problem
    theta: np.ndarray
    cost: float

    def summary(self) -> dict[str, Any]:
        p = self.problem
        return {"model": self.model.name, "parameters": self.model.as_dict(self.theta), "cost": self.cost,
                "vaf": p.vaf(self.theta), "bic": p.bic(self.cost, len(self.model.names))}


@dataclass
class Diagnosis:
    file: str
    base_model: str
    final_model: str
    named_effects: list[str]
    steps: list[dict[str, Any]]
    fits: list[Fit] = field(default_factory=list, repr=False)

    validation: list[dict[str, Any]] | None = None
    alpha: float = 0.01

    def to_json(self) -> dict[str, Any]:
        out = {"file": self.file, "base_model": self.base_model, "final_model": self.final_model,
               "named_effects": self.named_effects, "alpha": self.alpha, "steps": self.steps}
        if self.validation is not None:
            out["validation"] = self.validation
        return out

    def validate(self, record: DataRecord, window: float | None = None, file: str = "") -> list[dict[str, Any]]:
        """Each step's fitted model on another run, without refitting: does the extension carry over?"""
        out = []
        for f in self.fits:
            problem = Problem(record, f.model, window, f.problem.initial if window is None else "auto")
            out.append({"file": file, "model": f.model.name, "vaf": problem.vaf(f.theta),
                        "cost": float(problem.cost(f.theta))})
        self.validation = out
        return out


def context_for(record: DataRecord, controlled_element: str | None, stick_gain: float | None,
                problem: Problem | None = None) -> EffectContext:
    expr = controlled_element or record.metadata.get("controlled_element") or "4/s^2"
    gain = stick_gain if stick_gain is not None else float(record.metadata.get("stick_gain", 0.2865))
    peak = float(np.max(np.abs(problem.u))) if problem is not None else None
    return EffectContext(parse_controlled_element(str(expr)), gain, peak)


def fit(model: PilotModel, record: DataRecord, window, starts: list[np.ndarray], seed: int, initial: str) -> Fit:
    """Fit ``model``: the global fast search where it is linear, plus local solves from ``starts``."""
    problem = Problem(record, model, window, initial)
    best_theta, best_cost = None, math.inf
    if model.is_linear:
        theta, _ = fit_fast(problem, seed)
        best_theta, best_cost = theta, float(problem.cost(theta))
    for start in starts:
        res = refine(problem, np.clip(start, model.lower, model.upper), max_nfev=60)
        c = float(np.mean(res.fun**2))
        if c < best_cost:
            best_theta, best_cost = res.x, c
    return Fit(model, problem, best_theta, best_cost)


def _starts(base: Fit, extended: PilotModel, effect, ctx: EffectContext,
            probe: dict[str, float] | None = None) -> list[np.ndarray]:
    """Warm starts: the base fit with the effect neutral, at the test's best probe, and at a few
    typical values."""
    values = base.model.as_dict(base.theta)
    neutral = effect.neutral(ctx)
    out = []
    trials = [neutral] + ([{**neutral, **probe}] if probe else [])
    for p in effect.parameters(ctx):
        for frac in (0.25, 0.75):
            trials.append({**neutral, p.name: p.lower + frac * (p.upper - p.lower)})
    for trial in trials:
        th = extended.nominal.copy()
        for k, v in {**values, **trial}.items():
            th[extended.index[k]] = v
        out.append(th)
    return out


def refit_score(base: Fit, ext: Fit, k: int) -> dict[str, Any]:
    """How much better the extended model fits: the likelihood ratio and the BIC improvement."""
    n = base.problem.nw
    lr = max(n * math.log(base.cost / ext.cost), 0.0) if ext.cost > 0 else math.inf
    return {"lr": lr, "bic_gain": lr - k * math.log(n), "vaf": ext.problem.vaf(ext.theta), "cost": ext.cost,
            "parameters": {p: v for p, v in ext.model.as_dict(ext.theta).items() if p not in base.model.names}}


def candidate_effects(model: PilotModel, record: DataRecord, requested: list[str] | None) -> list[str]:
    names = requested if requested else sorted(discover()[0])
    out = []
    for name in names:
        eff = get_effect(name)
        missing = [s for s in getattr(eff, "needs", ()) if not record.has(s)]
        if missing:
            if requested:
                raise PilotsimError(f"effect {name!r} needs signal(s) {', '.join(missing)}, which the data lack")
            continue
        if "ft" in getattr(eff, "needs", ()) and not np.any(record.ft):
            if requested:
                raise PilotsimError(f"effect {name!r} needs a target signal, and ft is zero throughout")
            continue
        why = eff.unsuitable(model)
        if why:
            if requested:
                raise PilotsimError(f"effect {name!r} cannot extend model {model.name!r}: {why}")
            continue
        out.append(name)
    return out


def diagnose(record: DataRecord, base_model: str | PilotModel = "pool2011", effects: list[str] | None = None,
             alpha: float = 0.01, max_steps: int = 3, window: float | None = None, seed: int = 0,
             initial: str = "auto", controlled_element: str | None = None, stick_gain: float | None = None,
             file: str = "", progress=None) -> Diagnosis:
    """Diagnose ``record`` from ``base_model`` (see the module text); ``progress(message)`` is told
    what is being done."""
    if not (0 < alpha < 1):
        raise PilotsimError(f"alpha must be between 0 and 1 (exclusive), got {alpha:g}")
    if max_steps < 0:
        raise PilotsimError("max_steps must be 0 or more")
    model = get_model(base_model) if isinstance(base_model, str) else base_model
    for name in effects or []:
        get_effect(name)  # unknown names fail before any fitting
    current = fit(model, record, window, [], seed, initial)
    ctx = context_for(record, controlled_element, stick_gain, current.problem)
    named: list[str] = []
    steps: list[dict[str, Any]] = []
    fits = [current]
    for step in range(max_steps + 1):
        entry = {**current.summary(), "added_effect": named[-1] if named else None,
                 "discrepancy": measure(current.problem, current.theta), "candidates": []}
        steps.append(entry)
        if step == max_steps:
            break
        names = candidate_effects(current.model, record, effects if step == 0 else
                                  [e for e in (effects or []) if e not in named] or None)
        names = [n for n in names if n not in named]
        if not names:
            break
        effs = {name: get_effect(name) for name in names}
        exts = {name: effs[name].extend(current.model, ctx) for name in names}
        clean = signature.noise_free(current, ctx)
        entry["directions"] = ("the fitted model's remnant-free closed loop" if clean is not None else
                               "the measured e and x (the fitted model's closed loop is unstable)")
        sigs = []
        for i, name in enumerate(names):
            sigs.append(signature.signatures(current, effs[name], exts[name], ctx, clean))
            if progress:
                progress(f"step {step + 1}: signatures of candidate {i + 1} of {len(names)} ({name})")
        tests = signature.score_tests(current, sigs, seed=seed + step, record=clean)
        for t in tests:
            t["df"] = len(effs[t["effect"]].parameters(ctx))
        entry["candidates"] = tests
        entry["family_p"] = min((t["p_adjusted"] for t in tests), default=1.0)
        if entry["family_p"] >= alpha:
            break
        # The calibrated test says the model misses something. Which effect explains it best is
        # a question for the refits: every candidate is refitted within its bounds and the largest
        # BIC improvement LR - k log N is named (a score at a badly wrong base fit can point at a
        # proxy: a hidden lead shows most clearly as motion feedback, while the refits tell them apart).
        usable = []
        for i, t in enumerate(tests):
            name, eff = t["effect"], effs[t["effect"]]
            if progress:
                progress(f"step {step + 1}: something is missing (p {entry['family_p']:.2g}); "
                         f"refitting candidate {i + 1} of {len(tests)} ({name})")
            ext = fit(exts[name], record, window, _starts(current, exts[name], eff, ctx, t.get("best_probe")),
                      seed, initial)
            t.update(refit_score(current, ext, t["df"]))
            if t["bic_gain"] > 0:
                usable.append((t, name, ext))
        if not usable:
            break
        sc, name, ext = max(usable, key=lambda item: item[0]["bic_gain"])
        named.append(name)
        current = ext
        fits.append(ext)
    return Diagnosis(file, model.name, current.model.name, named, steps, fits, alpha=alpha)
