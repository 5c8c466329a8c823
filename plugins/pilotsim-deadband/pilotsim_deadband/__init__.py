"""A stick dead band as a pilotsim effect: ``u -> sign(u) max(|u| - u_dead, 0)``.

Written against pilotsim's public effect API only (``pilotsim.models``: Parameter, PilotModel,
OutputNonlinearity; ``pilotsim.effects.EffectContext``). The dead band is an output
nonlinearity, so ``pilotsim simulate --effect dead_band`` runs the time-stepping loop and
``pilotsim diagnose`` identifies it through the same formula.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from pilotsim.models import OutputNonlinearity, Parameter, PilotModel

SIMULATION_FRACTION = 0.15  # u_dead in simulation, where not given: this share of the linear run's peak |u|
MAX_FRACTION = 0.6  # physical bound: a dead band wider than 60 % of the largest command leaves little to track


def dead_band(u: np.ndarray, width: np.ndarray) -> np.ndarray:
    """sign(u) max(|u| - width, 0): zero inside +-width, continuous outside (a module-level function,
    so that models using it can be pickled for parallel work)."""
    return np.sign(u) * np.maximum(np.abs(u) - width, 0.0)


class DeadBand:
    """A dead band of half-width ``u_dead`` on the pilot's control output (stick breakout)."""

    name: ClassVar[str] = "dead_band"
    description: ClassVar[str] = "stick dead band: commands smaller than u_dead give no deflection"
    needs: ClassVar[tuple[str, ...]] = ()

    def parameters(self, context) -> tuple[Parameter, ...]:
        peak = context.u_peak
        if peak is None or not peak > 0:  # simulation: the size of u is not known yet
            return (Parameter("u_dead", 0.003, 0.0, 1e3, "as u", "dead band half-width"),)
        # u's peak in data with a dead band is the true peak minus u_dead: the bound allows for it
        return (Parameter("u_dead", SIMULATION_FRACTION * peak, 0.0, MAX_FRACTION * peak, "as u",
                          "dead band half-width"),)

    def neutral(self, context) -> dict[str, float]:
        return {"u_dead": 0.0}

    def probes(self, context) -> list[dict[str, float]]:
        # the signature -clip(u, -u_dead, u_dead) changes shape with u_dead: a grid over its range
        peak = context.u_peak if context.u_peak and context.u_peak > 0 else 0.03
        return [{"u_dead": f * peak} for f in (0.03, 0.08, 0.15, 0.25, 0.4)]

    def unsuitable(self, model: PilotModel) -> str | None:
        if any(f.owner == self.name for f in model.nonlinearities):
            return "the model has a dead band already"
        return None

    def extend(self, model: PilotModel, context) -> PilotModel:
        term = OutputNonlinearity(self.name, ("u_dead",), dead_band, (("u_dead", SIMULATION_FRACTION),))
        return model.extended(self.name, self.parameters(context), nonlinearities=(term,))


__all__ = ["DeadBand", "dead_band"]
