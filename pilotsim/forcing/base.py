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
                raise PilotsimError(describe_validation_error(exc, f"forcing function {self.name!r}")) from None

    def signal(self, t: np.ndarray, context: ForcingContext) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def fourier(self, omega: np.ndarray, context: ForcingContext) -> np.ndarray | None:
        return None

    def describe(self) -> dict[str, Any]:
        """Name and parameters, JSON-ready (used as provenance metadata)."""
        return {"name": self.name, "params": self.params.model_dump(mode="json")}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"
