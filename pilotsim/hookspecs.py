"""Every plugin interface in one place: what a forcing function, an effect and a trial-file reader
must provide, the contexts pilotsim hands them, and the three entry-point groups they are found in.

pilotsim's own built-ins are registered through the same entry points as a third-party plugin
(``pyproject.toml``), and loaded by the one generic loader, :mod:`pilotsim.plugins`, which knows
no group: the groups are declared here (:data:`GROUPS`). How to write each kind of plugin:
``docs/plugins.md``.
"""

from __future__ import annotations

import json
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict
from pydantic_core import PydanticUndefined

from pilotsim import defaults
from pilotsim.models import Parameter, PilotModel
from pilotsim.plant import ControlledElement, parse_controlled_element
from pilotsim.plugins import PluginGroup, class_check
from pilotsim.records import DataRecord

# -- forcing functions (group pilotsim.forcing_functions) ------------------------------------------


@dataclass(frozen=True)
class ForcingContext:
    """What a forcing function may need to know about the run it is placed in.

    ``duration`` and ``measurement_window`` in seconds (the window is the final part of the run),
    ``fs`` in Hz, and the controlled element (a disturbance may be scaled through it).
    Signals are in radians; forcing-function parameters are in degrees, as in the paper.
    """

    duration: float = defaults.DURATION
    measurement_window: float = defaults.MEASUREMENT_WINDOW
    fs: float = defaults.FS
    controlled_element: ControlledElement = parse_controlled_element(defaults.CONTROLLED_ELEMENT)

    @property
    def window_start(self) -> float:
        """When the measurement window starts, s from the start of the run."""
        return self.duration - self.measurement_window


@runtime_checkable
class ForcingFunction(Protocol):
    """What pilotsim needs from a forcing-function plugin.

    ``Params`` is a pydantic model (``extra="forbid"``) of the function's parameters; the class is
    constructed with a validated instance of it.
    """

    name: ClassVar[str]
    Params: ClassVar[type[BaseModel]]
    params: BaseModel

    def signal(self, t: np.ndarray, context: ForcingContext) -> np.ndarray:
        """The signal in radians at times ``t`` (seconds from the start of the run)."""
        ...

    def fourier(self, omega: np.ndarray, context: ForcingContext) -> np.ndarray | None:
        """The analytic Fourier transform F(j omega) (rad s), or None where none exists."""
        ...


# -- effects (group pilotsim.effects) --------------------------------------------------------------


@dataclass(frozen=True)
class EffectContext:
    """What an effect may need: the controlled element and stick gain, and the size of u."""

    controlled_element: ControlledElement = parse_controlled_element(defaults.CONTROLLED_ELEMENT)
    stick_gain: float = defaults.STICK_GAIN
    u_peak: float | None = None  # max |u| of the data to be explained, where known


@runtime_checkable
class Effect(Protocol):
    """An extension of a pilot model that ``diagnose`` tests for and ``simulate`` can hide in data."""

    name: ClassVar[str]
    description: ClassVar[str]
    needs: ClassVar[tuple[str, ...]]  # signals the effect reads besides those of the model

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """Its parameters; ``Parameter.value`` is the nominal value used for simulation."""
        ...

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """Parameter values at which the extended model equals the base model."""
        ...

    # Optional: ``probes(context) -> list[dict[str, float]]``, the points of the parameter space at
    # which ``diagnose`` looks for the effect (see pilotsim.diagnose.signature); without it, one
    # probe at the parameters' nominal values. Optional: ``requires``, a dict from a field of
    # pilotsim.records.Experiment to the values under which the effect is possible. Optional:
    # ``starts(context) -> list[dict[str, float]]``, points of its parameters where ``diagnose``'s
    # refit starts searching besides its Sobol points (pilotsim.diagnose.refit.effect_starts).
    # Optional: ``generalises``, names of effects it contains (nearly) as a special case: diagnose
    # names it over one of them only where its likelihood ratio beyond that one's refit is significant.

    def unsuitable(self, model: PilotModel) -> str | None:
        """Why it cannot extend ``model`` (it is there already, ...), or None."""
        ...

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """``model`` with the effect added (through :meth:`PilotModel.extended`)."""
        ...


# -- trial-file readers (group pilotsim.readers) ---------------------------------------------------


class ReaderParams(BaseModel):
    """Base for a reader's options (a study file's ``[data] reader_params``): unknown keys are refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@runtime_checkable
class Reader(Protocol):
    """What pilotsim needs from a reader of a foreign trial-file format.

    A record's metadata may carry, besides the exchange format's keys (``display``, ``motion``,
    ``controlled_element``, ``stick_gain``, ``measurement_window``, ``units``): ``factors``
    (``{name: str}``, what the file itself says of the trial: subject, condition, ...) and ``lines``
    (``{"ft": [omega, ...], "fd": [...]}``, the angular frequencies of the forcing functions'
    sinusoids, rad/s). Every value must be JSON-serialisable.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    suffixes: ClassVar[tuple[str, ...]]  # file endings it reads, e.g. (".csv", ".npz")
    Params: ClassVar[type[BaseModel]]
    params: BaseModel

    def accepts(self, path: Path) -> str | None:
        """None if ``path`` is a trial this reader reads, else why it is not one (listed as skipped)."""
        ...

    def read(self, path: Path) -> list[DataRecord]:
        """The trial(s) in one file; a damaged file is a one-line PilotsimError naming it."""
        ...


# -- how each kind describes its parameters (pilotsim plugins) -------------------------------------

_BOUNDS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def describe_params(params: type[BaseModel]) -> list[dict[str, Any]]:
    """Each field of a parameters model: name, type, default, range (from its ``gt``/``ge``/``lt``/``le``
    constraints, as text such as ``> 0``, then any bound on other fields that a model validator checks,
    declared as text in ``json_schema_extra={"bounds": "< max_amplitude"}``), description; JSON-ready."""
    out = []
    for name, f in params.model_fields.items():
        bounds = [f"{sym} {getattr(m, key):g}" for m in f.metadata for key, sym in _BOUNDS.items()
                  if getattr(m, key, None) is not None]
        extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
        if extra.get("bounds"):
            bounds.append(str(extra["bounds"]))
        default = f.default if f.default is not PydanticUndefined else None
        if f.default_factory is not None:
            default = f.default_factory()  # type: ignore[call-arg]
        try:
            json.dumps(default)
        except (TypeError, ValueError):
            default = repr(default)
        choices = _choices(f.annotation)
        if choices:
            bounds.append("one of " + ", ".join(map(str, choices)))
        kind = "choice" if choices else _type_name(f.annotation)
        out.append({"name": name, "type": kind, "default": default, "range": ", ".join(bounds) or None,
                    "description": f.description or ""})
    return out


def _choices(annotation: Any) -> list[Any]:
    if typing.get_origin(annotation) is typing.Literal:
        return list(typing.get_args(annotation))
    return [c for a in typing.get_args(annotation) for c in _choices(a)]


def _type_name(annotation: Any) -> str:
    text = annotation.__name__ if isinstance(annotation, type) else str(annotation)
    return text.replace("typing.", "").replace("NoneType", "None")


def describe_forcing(cls: type) -> list[dict[str, Any]]:
    """The parameters of a forcing-function class: name, default, range, description."""
    return describe_params(cls.Params)  # type: ignore[attr-defined]


def describe_effect(cls: type, context: EffectContext | None = None) -> list[dict[str, Any]]:
    """An effect's parameters: name, default (the simulation value), range [lower, upper], neutral
    value, unit, description (in the default context: 4/s^2, u of unknown size)."""
    context = context or EffectContext()
    eff = cls()
    neutral = eff.neutral(context)
    return [{"name": p.name, "default": p.value, "range": [p.lower, p.upper], "neutral": neutral.get(p.name),
             "unit": p.unit, "description": p.description} for p in eff.parameters(context)]


def describe_reader(cls: type) -> list[dict[str, Any]]:
    """A reader's options (its ``Params``)."""
    return describe_params(cls.Params)  # type: ignore[attr-defined]


# -- the groups ------------------------------------------------------------------------------------

FORCING = PluginGroup("pilotsim.forcing_functions", "forcing function", class_check("Params", "signal"),
                      describe_forcing)
EFFECTS = PluginGroup("pilotsim.effects", "effect", class_check("name", "parameters", "neutral", "unsuitable", "extend"),
                      describe_effect)
READERS = PluginGroup("pilotsim.readers", "reader", class_check("Params", "read"), describe_reader)
GROUPS: tuple[PluginGroup, ...] = (FORCING, EFFECTS, READERS)
