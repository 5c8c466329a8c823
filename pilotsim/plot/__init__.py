"""Figures of every stage, as matplotlib Figures (``pilotsim.plot.base``: the conventions). matplotlib
is imported here and nowhere else in pilotsim."""

from typing import Any

from pilotsim.plot.base import PlotFigure, axes_grid, png
from pilotsim.plot.bode import bode, bode_comparison, open_loop
from pilotsim.plot.sweep import band_means, bias_and_spread, forcing_magnitudes, histograms, time_traces

# the figures of a diagnosis (pilotsim.plot.diagnosis) and of a multi-subject study (pilotsim.plot.study),
# loaded on first use: those modules import pilotsim.diagnose and pilotsim.study, which a Bode plot
# does not need. name -> (module, attribute; "" for the module itself)
_LAZY = {"diagnosis": ("diagnosis", ""), "diagnosis_traces": ("diagnosis", "traces"),
         "diagnosis_spectra": ("diagnosis", "residual_spectra"), "diagnosis_evidence": ("diagnosis", "evidence"),
         "study": ("study", ""), "study_measure": ("study", "measure"), "study_bode": ("study", "group_bode"),
         "study_margins": ("study", "margins"), "track": ("tracking", "trajectories")}

__all__ = ["PlotFigure", "axes_grid", "bode", "bode_comparison", "open_loop", "png", *_LAZY]
__all__ += ["band_means", "bias_and_spread", "forcing_magnitudes", "histograms", "time_traces"]  # a sweep's figures


def __getattr__(name: str) -> Any:
    """Load the diagnosis and study figures on first use (PEP 562)."""
    if name in _LAZY:
        import importlib

        where, attr = _LAZY[name]
        module = importlib.import_module(f"pilotsim.plot.{where}")
        return getattr(module, attr) if attr else module
    raise AttributeError(f"module 'pilotsim.plot' has no attribute {name!r}")
