"""Forcing functions: the plugin interface, the entry-point registry and the built-ins.

A forcing function is a class registered in the entry-point group ``pilotsim.forcing_functions``.
Plugins are loaded by :mod:`pilotsim.plugins`. The built-ins (``multisine``, ``ramp``, ``step``, ``zero``) are registered through pilotsim's own
entry points, exactly as a third-party plugin is; see ``docs/plugins.md``.
"""

from pilotsim.forcing.base import ForcingContext, ForcingFunction, ForcingFunctionBase
from pilotsim.forcing.registry import (PluginInfo, PluginProblem, create, describe_parameters, discover, evaluate,
                                       get_class, spectrum)

__all__ = [
    "ForcingContext",
    "ForcingFunction",
    "ForcingFunctionBase",
    "PluginInfo",
    "PluginProblem",
    "create",
    "describe_parameters",
    "discover",
    "evaluate",
    "get_class",
    "spectrum",
]
