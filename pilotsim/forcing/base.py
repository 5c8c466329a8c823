"""The forcing-function interface every plugin implements."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from pilotsim.errors import PilotsimError, describe_validation_error
from pilotsim.plant import ControlledElement, parse_controlled_element


@dataclass(frozen=True)
class ForcingContext:
    """What a forcing function may need to know about the run it is placed in.

    ``duration`` and ``measurement_window`` in seconds (the window is the final part of the run),
    ``fs`` in Hz, and the controlled element (a disturbance may be scaled through it).
    Signals are in radians; forcing-function parameters are in degrees, as in the paper.
    """

    duration: float = 90.0
    measurement_window: float = 81.92
    fs: float = 100.0
    controlled_element: ControlledElement = parse_controlled_element("4/s^2")

    @property
    def window_start(self) -> float:
        return self.duration - self.measurement_window


class ForcingParams(BaseModel):
    """Base for a forcing function's parameters: unknown keys are refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@runtime_checkable
class ForcingFunction(Protocol):
    """What pilotsim needs from a forcing function plugin.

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


class ForcingFunctionBase:
    """Convenience base class: validates parameters on construction; ``fourier`` defaults to None."""

    name: ClassVar[str] = "unnamed"
    Params: ClassVar[type[BaseModel]] = ForcingParams

    def __init__(self, params: BaseModel | dict[str, Any] | None = None, **kwargs: Any) -> None:
        if isinstance(params, self.Params):
            if kwargs:
                raise TypeError("pass either a Params instance or keyword parameters")
            self.params = params
        else:
            values = dict(params or {}, **kwargs)
            try:
                self.params = self.Params(**values)
            except ValidationError as exc:
                raise PilotsimError(describe_validation_error(exc, f"forcing function {self.name!r}")
                                    + valid_params_hint(exc, self.Params)) from None

    def signal(self, t: np.ndarray, context: ForcingContext) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def fourier(self, omega: np.ndarray, context: ForcingContext) -> np.ndarray | None:
        return None

    def describe(self) -> dict[str, Any]:
        """Name and parameters, JSON-ready (used as provenance metadata)."""
        return {"name": self.name, "params": self.params.model_dump(mode="json")}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


def valid_params_hint(exc: ValidationError, params: type[BaseModel]) -> str:
    """`` (valid parameters: a, b, c)`` where the error is an unknown parameter, else empty."""
    if not any(err.get("type") == "extra_forbidden" for err in exc.errors()):
        return ""
    names = list(params.model_fields)
    return f" (valid parameters: {', '.join(names) if names else 'none'})"


_BOUNDS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def describe_params(params: type[BaseModel]) -> list[dict[str, Any]]:
    """Each field of a parameters model: name, type, default, range (from its ``gt``/``ge``/``lt``/``le``
    constraints, as text such as ``> 0``, then any bound on other fields that a model validator checks,
    declared as text in ``json_schema_extra={"bounds": "< max_amplitude"}``), description; JSON-ready."""
    from pydantic_core import PydanticUndefined

    out = []
    for name, f in params.model_fields.items():
        bounds = [f"{sym} {getattr(m, key):g}" for m in f.metadata for key, sym in _BOUNDS.items()
                  if getattr(m, key, None) is not None]
        extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
        if extra.get("bounds"):
            bounds.append(str(extra["bounds"]))
        default = f.default if f.default is not PydanticUndefined else None
        if f.default_factory is not None:
            default = f.default_factory()
        try:
            import json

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
    import typing

    if typing.get_origin(annotation) is typing.Literal:
        return list(typing.get_args(annotation))
    return [c for a in typing.get_args(annotation) for c in _choices(a)]


def _type_name(annotation: Any) -> str:
    text = annotation.__name__ if isinstance(annotation, type) else str(annotation)
    return text.replace("typing.", "").replace("NoneType", "None")
