"""Effects: extensions of a pilot model that ``diagnose`` tests for and ``simulate --effect`` hides in data.

Effects are plugins in the entry-point group ``pilotsim.effects``, loaded by :mod:`pilotsim.plugins`;
the built-ins are registered the same way as a third-party effect would be and use only the public
model API of :mod:`pilotsim.models` (``docs/plugins.md``). An effect adds parameters (with physical
bounds and a neutral value at which it does nothing) and returns an extended
:class:`~pilotsim.models.PilotModel`. Calls into an effect that fail become one-line
:class:`~pilotsim.plugins.PluginFailure` errors naming it (:func:`safe_extend`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

import numpy as np

from pilotsim import defaults
from pilotsim.errors import PilotsimError, PluginFailure, guarded
from pilotsim.hookspecs import EFFECTS, Effect, EffectContext, describe_effect
from pilotsim.models import (MOTION, Channel, OutputNonlinearity, Parameter, PilotModel, Sensor, VisualGain, clip,
                             get_model, linear_drift, sigmoid_adaptation)
from pilotsim.plant import ControlledElement, plant_of
from pilotsim.plugins import PluginInfo, PluginProblem
from pilotsim.records import DataRecord

GROUP = EFFECTS.group


class TargetFeedforward:
    """Pursuit/precognitive feedforward from the target: K_ff H_c^{-1}/K_du, a second-order low-pass
    at omega_ff, a delay tau_ff (and the shared neuromuscular dynamics)."""

    name = "target_feedforward"
    description = "feedforward from ft through the inverse controlled element"
    needs = ("ft",)
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {"display": ("pursuit", "preview")}  # the pilot must see the target

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """K_ff, omega_ff and tau_ff: the feedforward gain (1 inverts the controlled element exactly), the
        low-pass frequency and the delay."""
        return (Parameter("K_ff", 0.8, 0.0, 1.5, "-", "feedforward gain (1: the exact inverse)"),
                Parameter("omega_ff", 8.0, 2.0, 40.0, "rad/s", "feedforward low-pass frequency"),
                Parameter("tau_ff", 0.15, 0.0, 1.0, "s", "feedforward delay"))

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """K_ff = 0: no feedforward (the low-pass and the delay then act on nothing)."""
        return {"K_ff": 0.0, "omega_ff": 8.0, "tau_ff": 0.15}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        """K_ff = 1 on a grid of low-pass frequencies (3 to 24 rad/s) and delays (0 to 0.6 s)."""
        # u is linear in K_ff: one gain, a grid over the low-pass and the delay
        return [{"K_ff": 1.0, "omega_ff": w, "tau_ff": t} for w in (3.0, 6.0, 12.0, 24.0)
                for t in (0.0, 0.1, 0.2, 0.3, 0.45, 0.6)]

    def unsuitable(self, model: PilotModel) -> str | None:
        """Refuses a model with a channel on ``ft`` already."""
        return "the model has a feedforward channel already" if any(ch.input == "ft" for ch in model.channels) else None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """Adds the channel ``ft`` -> K_ff H_c^{-1}/K_du, low-passed at omega_ff and delayed by tau_ff; a
        controlled element of relative degree over 2 is refused (a second-order low-pass cannot make its
        inverse proper)."""
        ce = context.controlled_element
        excess = len(ce.den) - len(ce.num)
        if excess > 2:
            raise PilotsimError(f"target_feedforward: the inverse of {ce.expression!r} (relative degree {excess}) "
                                "is too improper for a second-order low-pass")
        inverse = Sensor(f"inverse {ce.expression}", tuple(ce.den), tuple(np.asarray(ce.num) * context.stick_gain))
        ch = Channel("ft", "K_ff", "tau_ff", sensor=inverse, lowpass="omega_ff")
        return model.extended(self.name, self.parameters(context), channels=model.channels + (ch,))


class MotionFeedback:
    """The pool2011 motion channel, -s^2 H_scc K_pm e^{-tau_m s} H_nm on x, added to a visual-only model."""

    name = "motion_feedback"
    description = "vestibular feedback of attitude x (pool2011's motion channel)"
    needs = ("x",)
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {"motion": (True,)}  # the simulator must move

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """K_pm and tau_m, the motion gain and delay, with pool2011's nominal values and bounds."""
        return (Parameter("K_pm", 4.0, 0.0, 10.0, "-", "motion gain"),
                Parameter("tau_m", 0.2, 0.0, 1.0, "s", "motion time delay"))

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """K_pm = 0: no motion feedback."""
        return {"K_pm": 0.0, "tau_m": 0.2}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        """K_pm = 1 at delays from 0.1 to 0.7 s (u is linear in K_pm: one gain is enough)."""
        return [{"K_pm": 1.0, "tau_m": t} for t in (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7)]

    def unsuitable(self, model: PilotModel) -> str | None:
        """Refuses a model with a channel on ``x`` already."""
        return "the model has a motion channel already" if any(ch.input == "x" for ch in model.channels) else None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """Adds pool2011's motion channel (``pilotsim.models.MOTION``) to the model's channels."""
        return model.extended(self.name, self.parameters(context), channels=model.channels + (MOTION,))


class _VisualTerm:
    name: ClassVar[str]
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {}  # possible in any experiment
    param: ClassVar[Parameter]
    slot: ClassVar[str]
    probe_values: ClassVar[tuple[float, ...]]

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        return (self.param,)

    def neutral(self, context: EffectContext) -> dict[str, float]:
        return {self.param.name: 0.0}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        return [{self.param.name: v} for v in self.probe_values]

    def unsuitable(self, model: PilotModel) -> str | None:
        ch = model.visual_channel()
        if ch is None:
            return "the model has no visual channel"
        if getattr(ch, self.slot):
            return f"the visual channel has a {self.slot} already"
        if self.param.name in model.names:
            return f"the model has {self.param.name} already"
        return None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        ch = model.visual_channel()
        if ch is None:
            raise PilotsimError(f"{self.name}: model {model.name!r} has no visual channel")
        channels = model.replace_channel(ch, ch.replace(**{self.slot: self.param.name}))
        return model.extended(self.name, self.parameters(context), channels=channels)


class VisualLead(_VisualTerm):
    """A lead term (1 + T_L s) in the visual equalization."""

    name = "visual_lead"
    description = "visual lead (1 + T_L s)"
    needs = ()
    param = Parameter("T_L", 0.4, 0.0, 5.0, "s", "visual lead time constant")
    slot = "lead"
    probe_values = (1.0,)  # u is linear in T_L


class VisualLag(_VisualTerm):
    """A lag term 1/(1 + T_I s) in the visual equalization."""

    name = "visual_lag"
    description = "visual lag 1/(1 + T_I s)"
    needs = ()
    param = Parameter("T_I", 1.0, 0.0, 10.0, "s", "visual lag time constant")
    slot = "lag"
    probe_values = (0.3, 0.6, 1.0, 2.0, 4.0, 8.0)


class GainDrift:
    """The visual gain changing linearly over the run: K_pv (1 + K_drift (t - t_mid)/T_window)."""

    name = "gain_drift"
    description = "visual gain drifting linearly over the measurement window"
    needs = ()
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {}

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """K_drift: the change of the visual gain over the measurement window, as a fraction of K_pv."""
        return (Parameter("K_drift", 0.6, -0.9, 0.9, "-", "change of the visual gain over the window, fraction"),)

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """K_drift = 0: a constant visual gain."""
        return {"K_drift": 0.0}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        """One probe, K_drift = 0.5."""
        return [{"K_drift": 0.5}]  # u is linear in K_drift

    def unsuitable(self, model: PilotModel) -> str | None:
        """Refuses a model without a visual channel, or one whose visual gain varies already."""
        if model.visual_channel() is None:
            return "the model has no visual channel"
        return "the model drifts already" if model.visual_gains else None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """Adds the factor 1 + K_drift tau on the visual channels (:func:`pilotsim.models.linear_drift`)."""
        return model.extended(self.name, self.parameters(context),
                              visual_gains=(VisualGain(self.name, ("K_drift",), linear_drift),))


ADAPT_RATE_MIN = 2 * np.log(9.0)  # per window: the 10-90 % change within the window (slower is a straight line)
ADAPT_RATE_MAX = 20.0 * defaults.MEASUREMENT_WINDOW  # per window: 20/s over the paper's 81.92-s window (a step)
ADAPT_MIDPOINTS = tuple(np.round(np.linspace(-0.4, 0.4, 17), 3))  # the probes' and starts' midpoints
ADAPT_PROBE_RATES = (ADAPT_RATE_MIN, 15.0, 50.0, ADAPT_RATE_MAX)  # 10-90 % over 82, 24, 7 and 0.2 s


class GainAdaptation:
    """The visual gain adapting along a sigmoid (Zaal et al. 2016) within the window: K_pv is its value
    at the midpoint mid_adapt, (before + after) / 2; it goes from K_pv (1 - K_adapt/2) before to
    K_pv (1 + K_adapt/2) after at rate rate_adapt (window units)."""

    name = "gain_adaptation"
    description = "visual gain changing along a sigmoid within the measurement window"
    needs = ()
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {}
    generalises: ClassVar[tuple[str, ...]] = ("gain_drift",)  # named over it only where the data need a sigmoid

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """K_adapt, the change (after - before) / K_pv, K_pv the gain at the midpoint (-1.6 to 1.6: up to
        nine-fold either way); mid_adapt, the midpoint as a fraction of the window from its centre,
        inside it with 10 % to spare at either end (-0.4 to 0.4); rate_adapt, the logistic's rate per
        window length, from 2 ln 9 (10-90 % of the change over the whole window) to 20/s over the paper's
        81.92-s window (10-90 % in 0.22 s, the pilot's delay)."""
        return (Parameter("K_adapt", 0.4, -1.6, 1.6, "-", "change of the visual gain, (after - before) / K_pv"),
                Parameter("mid_adapt", 0.0, -0.4, 0.4, "window", "midpoint of the change, from the window's centre"),
                Parameter("rate_adapt", 50.0, ADAPT_RATE_MIN, ADAPT_RATE_MAX, "1/window",
                          "rate of the logistic change, per window length"))

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """K_adapt = 0: a constant visual gain (the midpoint and the rate then act on nothing)."""
        return {"K_adapt": 0.0, "mid_adapt": 0.0, "rate_adapt": 50.0}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        """K_adapt = 1 (u is linear in it) at midpoints every 5 % of the window from -0.4 to 0.4 and four
        rates (10-90 % of the change over 82, 24, 7 and 0.2 s of the paper's window)."""
        return [{"K_adapt": 1.0, "mid_adapt": float(m), "rate_adapt": float(r)}
                for m in ADAPT_MIDPOINTS for r in ADAPT_PROBE_RATES]

    def starts(self, context: EffectContext) -> list[dict[str, float]]:
        """Where a refit starts (the cost is far from quadratic in the midpoint and the rate): the probes'
        midpoints and rates, each with a fall and a rise by 40 and 80 % of the gain at the midpoint."""
        return [{**p, "K_adapt": k} for p in self.probes(context) for k in (-0.8, -0.4, 0.4, 0.8)]

    def unsuitable(self, model: PilotModel) -> str | None:
        """Refuses a model without a visual channel, or one whose visual gain varies already."""
        if model.visual_channel() is None:
            return "the model has no visual channel"
        return "the model's visual gain varies already" if model.visual_gains else None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """Adds the factor 1 + K_adapt (1 / (1 + exp(-rate_adapt (tau - mid_adapt))) - 1/2) on the visual
        channels (:func:`pilotsim.models.sigmoid_adaptation`)."""
        gain = VisualGain(self.name, ("K_adapt", "mid_adapt", "rate_adapt"), sigmoid_adaptation)
        return model.extended(self.name, self.parameters(context), visual_gains=(gain,))


class ControlSaturation:
    """The control output clipped at +-u_max."""

    name = "control_saturation"
    description = "control output clipped at a limit"
    needs = ()
    requires: ClassVar[dict[str, tuple[Any, ...]]] = {}

    def parameters(self, context: EffectContext) -> tuple[Parameter, ...]:
        """u_max, the control limit: 0.7 x the peak |u| of the data, within 0.05 to 2 x that peak; where the
        peak is not known, 0.03 within 1e-6 to 1e3."""
        peak = context.u_peak
        if peak is None or not peak > 0:
            return (Parameter("u_max", 0.03, 1e-6, 1e3, "as u", "control limit"),)
        return (Parameter("u_max", 0.7 * peak, 0.05 * peak, 2.0 * peak, "as u", "control limit"),)

    def neutral(self, context: EffectContext) -> dict[str, float]:
        """u_max at its upper bound (twice the data's peak |u|, else 1e3): a limit u does not reach."""
        return {"u_max": self.parameters(context)[0].upper}

    def probes(self, context: EffectContext) -> list[dict[str, float]]:
        """u_max at 0.4 to 0.9 x the peak |u| (taken as 0.03 where it is not known)."""
        peak = context.u_peak if context.u_peak and context.u_peak > 0 else 0.03
        return [{"u_max": f * peak} for f in (0.4, 0.5, 0.6, 0.7, 0.8, 0.9)]

    def unsuitable(self, model: PilotModel) -> str | None:
        """Refuses a model that saturates already."""
        return "the model saturates already" if any(f.owner == self.name for f in model.nonlinearities) else None

    def extend(self, model: PilotModel, context: EffectContext) -> PilotModel:
        """Adds the clip of u at +-u_max (:func:`pilotsim.models.clip`) after the channels; in simulation an
        unset u_max is half the peak |u| of the same run without it."""
        # u_max defaults in simulation to half the linear run's peak |u|
        return model.extended(self.name, self.parameters(context),
                              nonlinearities=(OutputNonlinearity(self.name, ("u_max",), clip, (("u_max", 0.5),)),))


def discover() -> tuple[dict[str, PluginInfo], tuple[PluginProblem, ...]]:
    """All effect plugins and the problems met loading them (loaded once per process); warns about
    the problems on stderr, once."""
    return EFFECTS.discover()


def get_effect(name: str) -> Effect:
    """An instance of effect ``name`` (one-line errors for unknown, unusable or failing plugins)."""
    cls = EFFECTS.get_class(name)
    with guarded("effect", name, "its constructor"):
        return cls()


def _effect_name(effect: Effect) -> str:
    return str(getattr(effect, "name", type(effect).__name__))


def safe_call(effect: Effect, method: str, *args: Any) -> Any:
    """``effect.method(*args)``, any failure a one-line :class:`PluginFailure` naming the effect."""
    name = _effect_name(effect)
    with guarded("effect", name, method):
        return getattr(effect, method)(*args)


def safe_extend(effect: Effect, model: PilotModel, context: EffectContext) -> PilotModel:
    """``effect.extend(model, context)``, checked: the result must be a :class:`PilotModel` with the
    effect's parameters added. Any failure (``extend`` raising, a wrong result) is a
    :class:`PluginFailure` (a :class:`PilotsimError`) whose ``plugin`` is the effect's name, for
    callers such as ``diagnose`` to skip that candidate and say why."""
    name = _effect_name(effect)
    with guarded("effect", name, "extend"):
        params = tuple(effect.parameters(context))
        out = effect.extend(model, context)
    if not isinstance(out, PilotModel):
        raise PluginFailure(f"effect {name!r}: extend returned {type(out).__name__}, not a PilotModel", name, "effect")
    missing = [p.name for p in params if p.name not in out.index]
    if missing:
        raise PluginFailure(f"effect {name!r}: the extended model lacks its parameter(s) {missing}", name, "effect")
    return out


def extend_model(model: PilotModel, names: list[str], context: EffectContext) -> PilotModel:
    """``model`` extended by the effects ``names`` in order (one-line errors naming the effect)."""
    for n in names:
        eff = get_effect(n)
        why = safe_call(eff, "unsuitable", model)
        if why:
            raise PilotsimError(f"effect {n!r} cannot extend model {model.name!r}: {why}")
        model = safe_extend(eff, model, context)
    return model


describe_parameters = describe_effect  # an effect's parameters (``pilotsim plugins``)


def split_model_name(name: str) -> tuple[str, list[str]]:
    """``"visual-lead+target_feedforward"`` -> ``("visual-lead", ["target_feedforward"])``."""
    parts = [p.strip() for p in str(name).split("+")]
    if not all(parts):
        raise PilotsimError(f"model {name!r}: an empty name between '+' (write base+effect, e.g. "
                            "visual-lead+target_feedforward)")
    return parts[0], parts[1:]


def build_model(model: str | PilotModel = defaults.MODEL, effects: Sequence[str] = (), *,
                controlled_element: str | ControlledElement | None = None, stick_gain: float | None = None,
                u_peak: float | None = None, record: DataRecord | None = None) -> PilotModel:
    """The one way a pilot model is built, everywhere in pilotsim: a preset (or a model), extended
    by effects in order. ``model`` may name them itself, ``"base+effect+effect"``; ``effects`` are
    added after those.

    Effects may depend on the experiment (the feedforward inverts the controlled element, a limit
    scales with u): ``controlled_element`` and ``stick_gain`` default to ``record``'s metadata, else
    the paper's (4/s^2, 0.2865); ``u_peak`` to the largest |u| of ``record`` (else unknown).
    A model built without effects is the preset itself, whatever the plant.
    """
    if isinstance(model, PilotModel):
        base, names = model, list(effects)
    else:
        base_name, names = split_model_name(model)
        base, names = get_model(base_name), names + list(effects)
    if not names:
        return base
    if isinstance(controlled_element, ControlledElement):
        element, gain = controlled_element, stick_gain if stick_gain is not None else defaults.STICK_GAIN
        if record is not None and stick_gain is None:
            gain = plant_of(record.metadata).stick_gain
    else:
        plant = plant_of(record.metadata if record is not None else {}, controlled_element, stick_gain)
        element, gain = plant.element, plant.stick_gain
    if u_peak is None and record is not None and record.u is not None:
        u_peak = float(np.max(np.abs(record.u)))
    return extend_model(base, names, EffectContext(element, gain, u_peak))


def exclusion_reason(effect: Effect, experiment: Any) -> str | None:
    """Why the experiment rules ``effect`` out, or None where it allows it (or does not say).

    ``effect.requires`` (optional; none means no requirement) maps a field of
    :class:`pilotsim.records.Experiment` (``display``, ``motion``) to the values that make the effect
    possible. An unknown field (None) rules nothing out."""
    for key, allowed in (getattr(effect, "requires", None) or {}).items():
        value = getattr(experiment, key, None)
        if value is None or value in tuple(allowed):
            continue
        def show(v: Any) -> str:
            return str(v).lower() if isinstance(v, bool) else str(v)
        return (f"needs {key} {' or '.join(show(a) for a in allowed)}; "
                f"the experiment's {key} is {show(value)}")
    return None
