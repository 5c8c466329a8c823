"""The typed records of a diagnosis: its steps, their candidates, and what was left out and why.

A step's fit (:class:`~pilotsim.records.FitResult`) holds its model, parameters, cost, VAF, BIC and
convergence, and a candidate's refit the same of the extended model; the records here do not
repeat them (they are properties), and :meth:`Diagnosis.to_json` writes them where the JSON has
always had them (``steps[i].vaf``, ``candidates[j].cost``, ...).
"""

from __future__ import annotations

from typing import Any, Literal, cast

from pydantic import BaseModel, ConfigDict, Field

from pilotsim.diagnose.discrepancy import Discrepancy
from pilotsim.diagnose.refit import ModelFit
from pilotsim.identify import Initial, validate
from pilotsim.records import DataRecord, Experiment, FitResult, Validation, json_ready


class Candidate(BaseModel):
    """One candidate effect at one step: its calibrated score test and, where refitted, the refit.

    ``df``: the effect's number of parameters; ``statistic``, ``p_value``, ``p_adjusted``,
    ``probes``, ``best_probe``, ``z``: the score test (:class:`pilotsim.diagnose.signature.ScoreTest`;
    ``p_adjusted`` is the family-wise p, min-p over all candidates); ``lr``, ``bic_gain``,
    ``parameters`` (the added parameters' fitted values), ``starts``, ``refit``: the refit, where
    there is one; ``lr_p``: the family-wise p of the refit's likelihood ratio against its null under
    the fitted base model (see docs/diagnose.md, "When the base model is far off"); ``named_by``:
    which of the two named the effect (the likelihood ratio only where the score test is not
    significant and the refit removes at least 10 % of the residual power); ``note``: why a refit
    cannot name the effect; ``beyond`` and ``beyond_p``: for an effect that generalises another
    (``gain_adaptation`` a ``gain_drift``), that effect and the p of this one's likelihood ratio
    beyond its refit (below alpha, the data need the generalisation; see docs/diagnose.md)."""

    model_config = ConfigDict(extra="forbid")

    effect: str
    df: int = 0
    statistic: float = 0.0
    p_value: float = 1.0
    p_adjusted: float = 1.0
    probes: int = 0
    best_probe: dict[str, float] | None = None
    z: float | None = None
    # the refit (absent where the step did not refit)
    lr: float | None = None
    bic_gain: float | None = None
    parameters: dict[str, float] | None = None
    starts: int | None = None
    note: str | None = None
    lr_p: float | None = None
    named_by: Literal["score test", "likelihood ratio"] | None = None
    beyond: str | None = None
    beyond_p: float | None = None
    refit: FitResult | None = None

    @property
    def vaf(self) -> float | None:
        """The refit's VAF, %, or None where there is no refit."""
        return None if self.refit is None else self.refit.vaf

    @property
    def cost(self) -> float | None:
        """The refit's cost, or None where there is no refit."""
        return None if self.refit is None else self.refit.cost

    @property
    def converged(self) -> bool | None:
        """Whether the refit converged, or None where there is no refit."""
        return None if self.refit is None else self.refit.converged

    def to_json(self) -> dict[str, Any]:
        """The candidate as JSON, with the refit's VAF, cost and convergence beside its LR."""
        data = self.model_dump(mode="json")
        return _ordered(data, {"vaf": self.vaf, "cost": self.cost}, after="bic_gain",
                        more={"converged": self.converged}, more_after="parameters")


class Step(BaseModel):
    """One model in the sequence: its fit, the discrepancy measures, and the candidates tested
    (``directions`` says what the signatures were computed on; ``family_p`` is the smallest
    family-wise p of the score tests)."""

    model_config = ConfigDict(extra="forbid")

    added_effect: str | None = None
    discrepancy: Discrepancy
    candidates: list[Candidate] = Field(default_factory=list)
    family_p: float | None = None
    directions: str | None = None
    fit: FitResult

    @property
    def model(self) -> str:
        """The step's model (``base+effect+...``)."""
        return self.fit.model

    @property
    def parameters(self) -> dict[str, float]:
        """The fitted parameter values."""
        return self.fit.estimates

    @property
    def cost(self) -> float:
        """The fit's cost (mean squared output error over the window)."""
        return self.fit.cost

    @property
    def vaf(self) -> float:
        """The fit's variance accounted for, %."""
        return self.fit.vaf

    @property
    def bic(self) -> float:
        """The fit's BIC."""
        return self.fit.bic

    @property
    def converged(self) -> bool:
        """Whether the fit converged."""
        return self.fit.converged

    def to_json(self) -> dict[str, Any]:
        """The step as JSON: the fit's model, parameters, cost, VAF, BIC and convergence first."""
        data = self.model_dump(mode="json")
        data["candidates"] = [c.to_json() for c in self.candidates]
        head = {"model": self.model, "added_effect": data.pop("added_effect"), "parameters": self.parameters,
                "cost": self.cost, "vaf": self.vaf, "bic": self.bic, "converged": self.converged}
        return {**head, **data}


class Excluded(BaseModel):
    """An effect the experiment rules out (an effect's ``requires``), and why."""

    model_config = ConfigDict(extra="forbid")
    effect: str
    reason: str


class Skipped(BaseModel):
    """An effect dropped from the candidates because it failed (a plugin's fault), and how."""

    model_config = ConfigDict(extra="forbid")
    effect: str
    error: str


class Diagnosis(BaseModel):
    """The result of a diagnosis (:func:`pilotsim.diagnose.diagnose`). ``experiment_known`` is False
    where neither the file's metadata nor the caller said what the display and motion were: then
    every effect is a candidate. ``fits`` are the steps' fitted models (model, problem, theta), for
    the figures and :meth:`validate_on`; they are not part of the JSON."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    file: str
    base_model: str
    final_model: str
    named_effects: list[str]
    alpha: float
    experiment: Experiment
    excluded: list[Excluded] = Field(default_factory=list)
    skipped: list[Skipped] = Field(default_factory=list)
    warnings: list[str] = Field(default_factory=list)
    steps: list[Step]
    validation: list[Validation] | None = None
    fits: list[ModelFit] = Field(default_factory=list, exclude=True, repr=False)

    @property
    def experiment_known(self) -> bool:
        """Whether the experiment (display, motion) is known at all."""
        return self.experiment.known

    def to_json(self) -> dict[str, Any]:
        """The diagnosis as strict JSON (:func:`pilotsim.records.json_ready`): NaN is null."""
        data = self.model_dump(mode="json")
        data["steps"] = [s.to_json() for s in self.steps]
        return json_ready(_ordered(data, {"experiment_known": self.experiment_known}, after="experiment"))

    def validate_on(self, record: DataRecord, *, window: float | None = None, file: str = "") -> list[Validation]:
        """Each step's fitted model on another run, without refitting (does the extension carry
        over?): :func:`pilotsim.identify.validate` of each step's fit. With no ``window``, the
        initial conditions of the fit are kept (periodic or zero), else decided for the record."""
        return [validate(f.result, record, window=window, model=f.model, file=file,
                         initial=cast(Initial, f.problem.initial) if window is None else "auto") for f in self.fits]

    def with_validation(self, record: DataRecord, *, window: float | None = None, file: str = "") -> Diagnosis:
        """A copy of this diagnosis whose ``validation`` is :meth:`validate_on` ``record``."""
        return self.model_copy(update={"validation": self.validate_on(record, window=window, file=file)})


def _ordered(data: dict[str, Any], extra: dict[str, Any], *, after: str, more: dict[str, Any] | None = None,
             more_after: str = "") -> dict[str, Any]:
    """``data`` with ``extra`` inserted after key ``after`` (and ``more`` after ``more_after``)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        out[key] = value
        if key == after:
            out.update(extra)
        if more and key == more_after:
            out.update(more)
    return out
