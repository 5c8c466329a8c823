"""pilotsim: forcing functions, closed-loop simulation and identification of pilot models.

The notebook API, ``import pilotsim as ps``::

    rec = ps.simulate(seed=1)                       # DataRecord (the paper's run)
    fit = ps.identify(rec, "pool2011")              # FitResult: fit.parameters["K_pv"].value, .stderr
    res = ps.frf(rec, fit=fit)                      # FrfResult: complex responses, margins
    fig = ps.plot.bode(res)                         # a matplotlib Figure; the backend is left alone

Vocabulary used everywhere (code, files, CLI, docs): signals ``t, ft, fd, e, x, u`` (time, target,
disturbance, error, controlled-element output, pilot control output) and parameters ``K_pv, T_L,
T_I, K_pm, tau_v, tau_m, omega_nm, zeta_nm`` (``docs/vocabulary.md``).

The names below are loaded when first used, so that ``import pilotsim`` (and every command of the
CLI) does not pay for the modules it does not need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from pilotsim.errors import PilotsimError
from pilotsim.version import __version__

# name -> "module:attribute" (or "module" for a subpackage)
_API = {
    # stages
    "simulate": "pilotsim.simulate:simulate",
    "identify": "pilotsim.identify:identify",
    "validate": "pilotsim.identify:validate",
    "frf": "pilotsim.frf:estimate_frf",
    "design": "pilotsim.design:predict_conditions",
    "diagnose": "pilotsim.diagnose:diagnose",
    "sweep": "pilotsim.sweep:run_sweep",
    "read": "pilotsim.io:read_record",
    "write": "pilotsim.io:write_record",
    "model": "pilotsim.effects:build_model",
    "plot": "pilotsim.plot",
    "Study": "pilotsim.study:Study",
    "study_results": "pilotsim.study:load_results",
    "track": "pilotsim.track:track",
    # records
    "RunConfig": "pilotsim.records:RunConfig",
    "ForcingSpec": "pilotsim.records:ForcingSpec",
    "DataRecord": "pilotsim.records:DataRecord",
    "FitResult": "pilotsim.records:FitResult",
    "ParameterEstimate": "pilotsim.records:ParameterEstimate",
    "Validation": "pilotsim.records:Validation",
    "Experiment": "pilotsim.records:Experiment",
    "PilotModel": "pilotsim.models:PilotModel",
    "Parameter": "pilotsim.models:Parameter",
    "SweepConfig": "pilotsim.sweep:SweepConfig",
    "Condition": "pilotsim.sweep:Condition",
    "FrfResult": "pilotsim.frf:FrfResult",
    "Diagnosis": "pilotsim.diagnose:Diagnosis",
    "TrackResult": "pilotsim.track:TrackResult",
}

__all__ = sorted(["PilotsimError", "__version__", *_API])

if TYPE_CHECKING:  # what a type checker and an editor see: the same names, imported eagerly
    from pilotsim import plot
    from pilotsim.design import predict_conditions as design
    from pilotsim.diagnose import Diagnosis
    from pilotsim.diagnose import diagnose
    from pilotsim.effects import build_model as model
    from pilotsim.frf import FrfResult
    from pilotsim.frf import estimate_frf as frf
    from pilotsim.identify import identify, validate
    from pilotsim.io import read_record as read
    from pilotsim.io import write_record as write
    from pilotsim.models import Parameter, PilotModel
    from pilotsim.records import (DataRecord, Experiment, FitResult, ForcingSpec, ParameterEstimate, RunConfig,
                                  Validation)
    from pilotsim.simulate import simulate
    from pilotsim.study import Study
    from pilotsim.study import load_results as study_results
    from pilotsim.sweep import Condition, SweepConfig
    from pilotsim.sweep import run_sweep as sweep
    from pilotsim.track import TrackResult, track


def __getattr__(name: str) -> Any:
    """Load an API name on first use (PEP 562)."""
    target = _API.get(name)
    if target is None:
        raise AttributeError(f"module 'pilotsim' has no attribute {name!r}")
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    value = getattr(module, attr) if attr else module
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
