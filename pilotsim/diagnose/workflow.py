"""The step loop of a diagnosis: fit, measure, test every candidate along its signatures, refit
them, name the best one or stop (the method: :mod:`pilotsim.diagnose`).

Each step's results are returned, never handed back through the caller's lists: the candidates of
a step (:func:`candidate_effects`) with what the experiment excluded and the warnings, the score
tests with their likelihood-ratio null (:func:`pilotsim.diagnose.signature.score_tests`), the
refits (:func:`pilotsim.diagnose.refit.refit`). A plugin effect that fails in any call (a
:class:`~pilotsim.errors.PluginFailure`) is dropped from the candidates, warned about and listed
as skipped; any other error is pilotsim's own and surfaces.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Sequence

import numpy as np

from pilotsim import defaults
from pilotsim.diagnose import signature
from pilotsim.diagnose.discrepancy import measure
from pilotsim.diagnose.refit import FitSetup, ModelFit, fit_base, refit, refit_score
from pilotsim.diagnose.result import Candidate, Diagnosis, Excluded, Skipped, Step
from pilotsim.effects import build_model, discover, exclusion_reason, get_effect, safe_call, safe_extend
from pilotsim.errors import PilotsimError, PluginFailure
from pilotsim.hookspecs import Effect, EffectContext
from pilotsim.identify import check_excitation, one_blas_thread
from pilotsim.models import PilotModel
from pilotsim.plant import plant_of
from pilotsim.records import DataRecord, Experiment, FitResult

LARGE_GAIN = 0.10  # a refit removing this share of the residual power is checked by its LR's p

Initial = Literal["auto", "zero", "periodic"]
Progress = Callable[[str], None]
NamedBy = Literal["score test", "likelihood ratio"]


@dataclass(frozen=True)
class CandidateChoice:
    """The effects to test at a step (``names``), the effects the experiment rules out
    (``excluded``), those that failed when asked whether they apply (``skipped``: a plugin's fault)
    and the ``warnings`` to show."""

    names: list[str]
    excluded: list[Excluded] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def skip_note(name: str, exc: PluginFailure) -> tuple[Skipped, str]:
    """The skipped-effect record of a plugin failure, and the warning that says so."""
    return Skipped(effect=name, error=str(exc)), f"effect {name!r} failed and was dropped from the candidates: {exc}"


def candidate_effects(model: PilotModel, record: DataRecord, requested: Sequence[str] | None,
                      experiment: Experiment | None = None) -> CandidateChoice:
    """The effects to test on ``model``: ``requested`` (errors where one cannot apply; a warning
    where the experiment rules it out) or every installed one the data, the model and the
    experiment allow (those the experiment rules out are ``excluded``, with the reason). An effect
    whose ``unsuitable`` fails is ``skipped``, asked for or not."""
    experiment = experiment or Experiment()
    names = list(requested) if requested else sorted(discover()[0])
    out: list[str] = []
    excluded: list[Excluded] = []
    skipped: list[Skipped] = []
    warnings: list[str] = []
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
        try:
            why = safe_call(eff, "unsuitable", model)
        except PluginFailure as exc:
            skip, warning = skip_note(name, exc)
            skipped.append(skip)
            warnings.append(warning)
            continue
        if why:
            if requested:
                raise PilotsimError(f"effect {name!r} cannot extend model {model.name!r}: {why}")
            continue
        reason = exclusion_reason(eff, experiment)
        if reason:
            if not requested:
                excluded.append(Excluded(effect=name, reason=reason))
                continue
            warnings.append(f"effect {name!r} is impossible in this experiment ({reason}); tested because it was "
                            "asked for")
        out.append(name)
    return CandidateChoice(out, excluded, skipped, warnings)


@dataclass
class _Ledger:
    """What a diagnosis collects over its steps (each entry once)."""

    excluded: list[Excluded] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def add(self, choice: CandidateChoice) -> None:
        """A step's candidate choice: its exclusions, skips and warnings, each once."""
        for e in choice.excluded:
            if all(x.effect != e.effect for x in self.excluded):
                self.excluded.append(e)
        for s in choice.skipped:
            self.skip(s)
        for w in choice.warnings:
            if w not in self.warnings:
                self.warnings.append(w)

    def skip(self, skipped: Skipped, warning: str | None = None) -> None:
        """An effect dropped (the first time only, with its warning)."""
        if all(s.effect != skipped.effect for s in self.skipped):
            self.skipped.append(skipped)
            if warning is not None and warning not in self.warnings:
                self.warnings.append(warning)

    def failed(self, name: str, exc: PluginFailure) -> None:
        """Effect ``name`` failed (a plugin's fault): skipped, with a warning."""
        self.skip(*skip_note(name, exc))

    @property
    def skipped_names(self) -> set[str]:
        return {s.effect for s in self.skipped}


@dataclass(frozen=True)
class _Tested:
    """A candidate effect ready to be tested: the effect, its extension of the current model and
    its signatures."""

    effect: Effect
    extended: PilotModel
    signatures: signature.Signatures
    df: int


@dataclass(frozen=True)
class _Outcome:
    """One step's end: the step, and the refit of the effect it names (None: the loop stops)."""

    step: Step
    named: str | None = None
    fit: ModelFit | None = None


def _window_peak(record: DataRecord, window: float | None) -> float | None:
    """The largest |u| over the measurement window (an effect's scale, e.g. a control limit)."""
    if not record.has("u"):
        return None
    return float(np.max(np.abs(record.signal("u")[record.n - record.window_samples(window):])))


def _prepare(current: ModelFit, names: list[str], context: EffectContext, clean: DataRecord | None,
             ledger: _Ledger, step: int, progress: Progress | None) -> dict[str, _Tested]:
    """Each candidate's extension and signatures; a failing plugin effect is skipped."""
    out: dict[str, _Tested] = {}
    for i, name in enumerate(names):
        try:
            eff = get_effect(name)
            ext = safe_extend(eff, current.model, context)
            sig = signature.signatures(current, eff, ext, context, clean)
            df = len(safe_call(eff, "parameters", context))
        except PluginFailure as exc:  # a failing plugin effect is dropped, not fatal
            ledger.failed(name, exc)
            continue
        out[name] = _Tested(eff, ext, sig, df)
        if progress:
            progress(f"step {step + 1}: signatures of candidate {i + 1} of {len(names)} ({name})")
    return out


def refit_note(refit: FitResult, base_cost: float) -> str | None:
    """Why a refit cannot name its effect (it did not converge, or it ended above the model it
    extends, beyond the solver's tolerance), or None."""
    if not refit.converged:
        return "the refit did not converge: it cannot name the effect"
    if refit.cost > base_cost * (1 + 1e-9):
        return "the refit ended above the model it extends: it cannot name the effect"
    return None


def choose(candidates: Sequence[Candidate], base_cost: float, *, significant: bool,
           alpha: float) -> tuple[str | None, NamedBy]:
    """The effect a step names, and by what: among the candidates whose refit converged, fits at
    least as well as the base model (cost ``base_cost``) and improves its BIC, the largest BIC
    gain (the first of equals). Where the score test is not ``significant``, only a refit that
    removes at least ``LARGE_GAIN`` of the residual power and whose likelihood ratio's p is below
    ``alpha`` qualifies (named by the likelihood ratio). Of a candidate that generalises another
    that qualifies (``Candidate.beyond``), only one stays: the general one where its likelihood
    ratio beyond the other's refit has a p (``beyond_p``) below ``alpha``, else the other (the BIC
    gain of a coloured residual favours the effect with more parameters). None: nothing qualifies."""
    ok = [c for c in candidates if c.refit is not None and c.refit.converged and c.bic_gain is not None
          and c.bic_gain > 0 and c.refit.cost <= base_cost]
    how: NamedBy = "score test"
    if not significant:
        # the score test's power is lost where the base model is badly wrong: a refit that
        # removes a large share of the residual power is named if its LR is significant
        how = "likelihood ratio"
        ok = [c for c in ok if c.refit is not None and c.refit.cost <= (1 - LARGE_GAIN) * base_cost
              and c.lr_p is not None and c.lr_p < alpha]
    # an effect that generalises another competes with it through its likelihood ratio beyond the
    # other's refit: significant, the data need the generalisation; else the simpler effect stays
    names = {c.effect for c in ok}
    for c in [c for c in ok if c.beyond in names and c.beyond_p is not None]:
        drop = c.beyond if c.beyond_p < alpha else c.effect
        ok = [x for x in ok if x.effect != drop]
    if not ok:
        return None, how
    return max(ok, key=lambda c: c.bic_gain if c.bic_gain is not None else -math.inf).effect, how


def _run_step(current: ModelFit, added: str | None, names: list[str], context: EffectContext, setup: FitSetup, *,
              alpha: float, step: int, likelihood_ratio: bool, ledger: _Ledger,
              progress: Progress | None) -> _Outcome:
    """One step: the current fit measured, every candidate tested and, where the loop goes on,
    refitted; the effect named, if any (:func:`choose`)."""
    fit, discrepancy = current.result, measure(current.problem, current.theta)
    clean = signature.noise_free(current, context)
    tested = _prepare(current, names, context, clean, ledger, step, progress)
    if not tested:
        return _Outcome(Step(added_effect=added, discrepancy=discrepancy, fit=fit))
    directions = ("the fitted model's remnant-free closed loop" if clean is not None else
                  "the measured e and x (the fitted model's closed loop is unstable)")
    scores = signature.score_tests(current, [t.signatures for t in tested.values()], seed=setup.seed + step,
                                   record=clean)
    family_p = min((t.p_adjusted for t in scores.tests), default=1.0)
    significant = family_p < alpha
    fields: dict[str, dict[str, Any]] = {
        t.effect: dict(effect=t.effect, df=tested[t.effect].df, statistic=t.statistic, p_value=t.p_value,
                       p_adjusted=t.p_adjusted, probes=t.probes, best_probe=t.best_probe, z=t.z)
        for t in scores.tests}

    def finish(refits: dict[str, ModelFit] | None = None) -> _Outcome:
        cands = [Candidate(**f) for f in fields.values()]
        named, how = choose(cands, current.cost, significant=significant, alpha=alpha) if refits else (None, None)
        cands = [c.model_copy(update={"named_by": how}) if c.effect == named else c for c in cands]
        return _Outcome(Step(added_effect=added, discrepancy=discrepancy, candidates=cands, family_p=family_p,
                             directions=directions, fit=fit), named, refits[named] if refits and named else None)

    if not significant and not likelihood_ratio:
        return finish()
    # Refits: every candidate within its bounds. Where the calibrated score test says the model
    # misses something, the largest BIC improvement LR - k log N among converged refits is named
    # (a score at a badly wrong base fit can point at a proxy; the refits tell them apart).
    # Where it does not, a refit removing a large share of the residual power is checked by
    # its likelihood ratio's family-wise p under the fitted base model (signature.LRNull): a
    # badly wrong base model costs the score test its power exactly where the missing effect
    # is largest.
    refits: dict[str, ModelFit] = {}
    n = current.problem.nw
    for i, t in enumerate(scores.tests):
        if progress:
            progress(f"step {step + 1}: family p {family_p:.2g}; refitting candidate {i + 1} of "
                     f"{len(scores.tests)} ({t.effect})")
        cand = tested[t.effect]
        try:
            ext = refit(current, cand.extended, cand.effect, context, setup)
        except PluginFailure as exc:
            ledger.failed(t.effect, exc)
            fields[t.effect]["note"] = "the refit failed"
            continue
        score = refit_score(current, ext, cand.df)
        fields[t.effect].update(lr=score.lr, bic_gain=score.bic_gain, parameters=score.parameters,
                                starts=ext.starts, refit=ext.result, note=refit_note(ext.result, current.cost))
        if t.effect in scores.lr_null.samples:  # the refit's likelihood ratio against its null under the base model
            lr_lin = n * max(1.0 - ext.cost / current.cost, 0.0)  # the scale the null is drawn on
            _, fields[t.effect]["lr_p"] = scores.lr_null.p(t.effect, lr_lin)
        refits[t.effect] = ext
    for name, (other, p) in _beyond(tested, refits, current, clean, setup, step).items():
        fields[name].update(beyond=other, beyond_p=p)
    return finish(refits)


def _beyond(tested: dict[str, _Tested], refits: dict[str, ModelFit], current: ModelFit, clean: DataRecord | None,
            setup: FitSetup, step: int) -> dict[str, tuple[str, float]]:
    """For each candidate that generalises another candidate (its optional ``generalises``, names of
    effects), both refits converged: that effect and the p of how much better the candidate's refit
    fits than the other's (:func:`pilotsim.diagnose.signature.beyond_test`)."""
    out: dict[str, tuple[str, float]] = {}
    n = current.problem.nw
    for name, cand in tested.items():
        fit = refits.get(name)
        if fit is None or not fit.converged:
            continue
        for other in getattr(cand.effect, "generalises", ()):
            simple = refits.get(other)
            if simple is None or not simple.converged or other not in tested:
                continue
            lr = n * max(simple.cost - fit.cost, 0.0) / current.cost  # on the scale of the LR null
            p = signature.beyond_test(current, cand.signatures, tested[other].signatures, lr,
                                      seed=setup.seed + step, record=clean)
            out[name] = (other, p)
            break
    return out


@one_blas_thread()  # small matrices throughout: BLAS threads cost more than they give (identify.blas)
def diagnose(record: DataRecord, base_model: str | PilotModel = defaults.MODEL, *,
             effects: Sequence[str] | None = None, alpha: float = 0.01, max_steps: int = 3,
             window: float | None = None, seed: int = 0, initial: Initial = "auto",
             controlled_element: str | None = None, stick_gain: float | None = None,
             display: str | None = None, motion: bool | None = None, likelihood_ratio: bool = True,
             file: str = "", progress: Progress | None = None) -> Diagnosis:
    """Diagnose ``record`` from ``base_model`` (the method: :mod:`pilotsim.diagnose`).

    ``base_model`` is a preset, a preset with effects (``"visual-lead+target_feedforward"``) or a
    :class:`~pilotsim.models.PilotModel`, linear and time-invariant. ``effects``: the candidates
    (default: every installed effect the data, the model and the experiment allow). ``alpha``: the
    family-wise significance level; ``max_steps``: effects added at most. The plant
    (``controlled_element``, ``stick_gain``) and the experiment (``display``, ``motion``) default
    to the record's metadata. ``likelihood_ratio``: also name a large refit gain that the score test
    misses, by its likelihood ratio. ``file`` names the record in the result; ``progress(message)``
    is told what is being done.
    """
    if not (0 < alpha < 1):
        raise PilotsimError(f"alpha must be between 0 and 1 (exclusive), got {alpha:g}")
    if max_steps < 0:
        raise PilotsimError(f"max_steps must be 0 or more, got {max_steps}")
    experiment = Experiment.from_metadata(record.metadata, display, motion)
    plant = plant_of(record.metadata, controlled_element, stick_gain)
    peak = _window_peak(record, window)
    model = build_model(base_model, controlled_element=plant.element, stick_gain=plant.stick_gain, u_peak=peak)
    for name in effects or []:
        get_effect(name)  # unknown names fail before any fitting
    if all(record.has(k) for k in model.inputs + ["u"]):  # else the fit names the missing signals
        check_excitation(record, model.inputs, window, file)
    setup = FitSetup(record, window, initial, seed, plant)
    current = fit_base(model, setup)
    context = EffectContext(plant.element, plant.stick_gain, float(np.max(np.abs(current.problem.u))))
    named: list[str] = []
    ledger = _Ledger()
    steps: list[Step] = []
    fits = [current]
    for step in range(max_steps + 1):
        added = named[-1] if named else None
        remaining = None
        if step < max_steps and effects:
            remaining = [e for e in effects if e not in named]
        if step == max_steps or (effects and not remaining):  # the last step, or every effect asked for is in
            steps.append(Step(added_effect=added, discrepancy=measure(current.problem, current.theta),
                              fit=current.result))
            break
        choice = candidate_effects(current.model, record, remaining, experiment)
        ledger.add(choice)
        names = [n for n in choice.names if n not in named and n not in ledger.skipped_names]
        outcome = _run_step(current, added, names, context, setup, alpha=alpha, step=step,
                        likelihood_ratio=likelihood_ratio, ledger=ledger, progress=progress)
        steps.append(outcome.step)
        if outcome.named is None or outcome.fit is None:
            break
        named.append(outcome.named)
        current = outcome.fit
        fits.append(current)
    return Diagnosis(file=file, base_model=model.name, final_model=current.model.name, named_effects=named,
                     alpha=alpha, experiment=experiment, excluded=ledger.excluded, skipped=ledger.skipped,
                     warnings=ledger.warnings, steps=steps, fits=fits)


def diagnose_file(path: str | os.PathLike[str], base_model: str | PilotModel = defaults.MODEL, *,
                  group: str | None = None, validate_on: str | os.PathLike[str] | None = None,
                  validate_group: str | None = None, effects: Sequence[str] | None = None,
                  alpha: float = 0.01, max_steps: int = 3, window: float | None = None, seed: int = 0,
                  controlled_element: str | None = None, stick_gain: float | None = None,
                  display: str | None = None, motion: bool | None = None,
                  progress: Progress | None = None) -> Diagnosis:
    """Read ``path`` and diagnose it (:func:`diagnose`); where ``validate_on`` is given, that file
    is read and checked for excitation (named in its errors) before the diagnosis, and every
    step's model is evaluated on it afterwards, without refitting (``Diagnosis.validation``)."""
    from pilotsim.io import read_record

    record = read_record(path, group=group)
    other = read_record(validate_on, group=validate_group) if validate_on is not None else None
    if other is not None:  # before the diagnosis, by the file's name
        check_excitation(other, [k for k in ("e", "x") if other.has(k)], None, str(validate_on))
    result = diagnose(record, base_model, effects=effects, alpha=alpha, max_steps=max_steps, window=window,
                      seed=seed, controlled_element=controlled_element, stick_gain=stick_gain, display=display,
                      motion=motion, file=str(path), progress=progress)
    return result if other is None else result.with_validation(other, file=str(validate_on))
