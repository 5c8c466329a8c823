"""Pilot models: sums of channels with named, bounded parameters, evaluated fast and vectorized.

A channel maps one input signal (``e``, ``x``, ...) to a contribution to ``u``:

    sign * K * (1 + T_L s) / (1 + T_I s) * e^{-tau s} * H_sensor(s) * H_lowpass(s) * H_nm(s)

with ``H_nm = omega_nm^2 / (s^2 + 2 zeta_nm omega_nm s + omega_nm^2)`` shared by all channels and
exact (not Pade) delays. Parameter vectors ``theta`` are arrays whose last axis follows
``model.names``; any leading axes (a GA population, say) are carried through.

Beyond the linear channels a model may have two kinds of non-LTI terms (the hook effects use for
a drift, a saturation, a dead band, ...):

    u = sum_{non-visual channels} u_ch + g_1(tau) ... g_k(tau) * sum_{visual channels} u_ch   (+ remnant)
    u <- f_m(... f_1(u) ...)

``g`` are :class:`VisualGain` factors (time-varying visual gain; ``tau`` is time in the measurement
window as a fraction of its length, -0.5 .. 0.5) and ``f`` are :class:`OutputNonlinearity`
functions (static, applied in order). A model with either is simulated by the time-stepping loop
(:mod:`pilotsim.nonlinear`) and identified through the same formula (:mod:`pilotsim.identify.problem`).

This module is pilotsim's public model API: :class:`Parameter`, :class:`Channel`, :class:`Sensor`,
:class:`VisualGain`, :class:`OutputNonlinearity`, :class:`PilotModel` (with :meth:`PilotModel.extended`,
:meth:`PilotModel.visual_channel`, :meth:`PilotModel.replace_channel`, :meth:`PilotModel.linear_part`),
:func:`resolve_sensor`, the effects' time-varying and static functions (:func:`linear_drift`,
:func:`sigmoid_adaptation`, :func:`clip`) and the presets. Effect plugins build on it (``docs/plugins.md``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
from scipy.special import expit

from pilotsim.errors import PilotsimError, PluginFailure, guarded
from pilotsim.fourier import delay_response, fft_length, rfft_omega


@dataclass(frozen=True)
class Parameter:
    """A named model parameter: ``value`` is the nominal (simulation default) value, ``lower`` and
    ``upper`` the physical bounds identification searches within."""

    name: str
    value: float  # true/nominal value
    lower: float
    upper: float
    unit: str = "-"
    description: str = ""

    def __post_init__(self) -> None:
        if not (self.lower <= self.value <= self.upper):
            raise PilotsimError(f"parameter {self.name}: value {self.value:g} outside its bounds "
                                f"[{self.lower:g}, {self.upper:g}]")


@dataclass(frozen=True)
class Sensor:
    """Fixed rational dynamics num(s)/den(s) (ascending powers), e.g. the canals or an inverse plant."""

    name: str
    num: tuple[float, ...]
    den: tuple[float, ...]

    def __call__(self, s: np.ndarray) -> np.ndarray:
        from numpy.polynomial import polynomial as P

        return P.polyval(s, self.num) / P.polyval(s, self.den)


# Attitude x -> perceived angular acceleration through the canals: s^2 H_scc(s)
SCC = Sensor("scc", (0.0, 0.0, 1.0, 0.11), tuple(np.polynomial.polynomial.polymul([1.0, 5.9], [1.0, 0.005])))


SENSORS: dict[str, Sensor] = {"scc": SCC}
_SENSOR_CACHE: dict[tuple, np.ndarray] = {}


def resolve_sensor(sensor: "str | Sensor") -> Sensor:
    """A channel's sensor: a key of :data:`SENSORS` (``"scc"``) or a :class:`Sensor` as it is."""
    if isinstance(sensor, Sensor):
        return sensor
    try:
        return SENSORS[sensor]
    except KeyError:
        raise PilotsimError(f"unknown sensor {sensor!r} (known: {', '.join(SENSORS)})") from None


def sensor_response(sensor: "str | Sensor", s: np.ndarray) -> np.ndarray:
    """The sensor's response on grid s, remembered for the last few grids (it does not depend on theta)."""
    sen = resolve_sensor(sensor)
    key = (sen, s.shape, hash(s.tobytes()))
    hit = _SENSOR_CACHE.get(key)
    if hit is None:
        if len(_SENSOR_CACHE) > 32:
            _SENSOR_CACHE.clear()
        hit = _SENSOR_CACHE[key] = sen(s)
        hit.setflags(write=False)
    return hit


LOWPASS_ZETA = 2**-0.5


def lowpass_response(w: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Second-order low-pass w^2/(s^2 + sqrt(2) w s + w^2) and its denominator."""
    den = s**2 + 2 * LOWPASS_ZETA * w * s + w**2
    return w**2 / den, den


@dataclass(frozen=True)
class Channel:
    """One linear path from an input signal to u (see the module text). Parameter slots hold the
    *names* of model parameters (``gain``, ``delay`` required; ``lead``, ``lag``, ``lowpass``
    optional); ``sensor`` is fixed dynamics without parameters."""

    input: str  # signal name: "e", "x", ...
    gain: str
    delay: str
    sign: float = 1.0
    lead: str | None = None
    lag: str | None = None
    sensor: "str | Sensor | None" = None  # fixed dynamics: a key of SENSORS or a Sensor
    lowpass: str | None = None  # parameter: natural frequency of a second-order low-pass

    def param_names(self) -> list[str]:
        """The names in the channel's parameter slots (gain, lead, lag, delay, low-pass), the empty ones left out."""
        return [n for n in (self.gain, self.lead, self.lag, self.delay, self.lowpass) if n]

    def replace(self, **changes: Any) -> "Channel":
        """A copy with some fields changed, e.g. ``ch.replace(lead="T_L")``."""
        return dataclasses.replace(self, **changes)


def _values(model: "PilotModel", names: tuple[str, ...], theta: np.ndarray) -> list[np.ndarray]:
    theta = np.asarray(theta, float)
    return [theta[..., model.index[n], None] for n in names]


def _checked(owner: str, what: str, out: Any, shape: tuple[int, ...]) -> np.ndarray:
    out = np.asarray(out, float)
    try:
        fits = np.broadcast_shapes(out.shape, shape) == shape
    except ValueError:
        fits = False
    if not fits or not np.all(np.isfinite(out)):
        raise PluginFailure(f"effect {owner!r}: its {what} returned an array of shape {out.shape} for {shape}, "
                            "or non-finite values", owner, "effect")
    return np.broadcast_to(out, shape)


@dataclass(frozen=True)
class VisualGain:
    """A time-varying factor on the visual (``e``) channels' output: ``function(tau, *values)``.

    ``tau`` is time in the measurement window as a fraction of its length, centred (-0.5 at its
    first sample, about 0.5 at its last; before the window it continues below -0.5); ``values``
    are the parameters named in ``params``, each an array that broadcasts against ``tau`` (leading
    axes of a population of parameter vectors, then 1). ``owner`` names the effect for messages.
    ``function`` should be a module-level function (models are pickled for parallel work)."""

    owner: str
    params: tuple[str, ...]
    function: Callable[..., np.ndarray]

    def __call__(self, tau: np.ndarray, *values: np.ndarray) -> np.ndarray:
        with guarded("effect", self.owner, "its visual gain"):
            out = self.function(tau, *values)
        return _checked(self.owner, "visual gain", out, np.broadcast_shapes(np.shape(tau), *map(np.shape, values)))


@dataclass(frozen=True)
class OutputNonlinearity:
    """A static nonlinearity of the pilot's output, ``u -> function(u, *values)``, applied to the
    sum of all channels (in simulation the remnant included, as a stick passes it too).

    ``values`` are the parameters named in ``params`` (arrays broadcasting against ``u``).
    ``relative_defaults`` are ``(parameter, fraction)`` pairs: where ``simulate`` is not given that
    parameter, it uses ``fraction`` x the peak |u| of the same run without the nonlinearities
    (a limit or a dead band is only meaningful relative to the size of u)."""

    owner: str
    params: tuple[str, ...]
    function: Callable[..., np.ndarray]
    relative_defaults: tuple[tuple[str, float], ...] = ()

    def __call__(self, u: np.ndarray, *values: np.ndarray) -> np.ndarray:
        with guarded("effect", self.owner, "its output nonlinearity"):
            out = self.function(u, *values)
        return _checked(self.owner, "output nonlinearity", out,
                        np.broadcast_shapes(np.shape(u), *map(np.shape, values)))


def linear_drift(tau: np.ndarray, k: np.ndarray) -> np.ndarray:
    """1 + k tau: the visual gain changing by the fraction k over the window (``gain_drift``)."""
    return 1 + k * tau


def sigmoid_adaptation(tau: np.ndarray, k: np.ndarray, midpoint: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """1 + k (1 / (1 + exp(-rate (tau - midpoint))) - 1/2): the visual gain changing along a logistic
    from 1 - k/2 to 1 + k/2 of its value at ``midpoint``, ``rate`` per window length
    (``gain_adaptation``; tau, midpoint and rate in window units, as :class:`VisualGain`'s tau)."""
    return 1 + k * (expit(rate * (tau - midpoint)) - 0.5)


def clip(u: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """u clipped at +-limit (``control_saturation``)."""
    return np.clip(u, -limit, limit)


@dataclass(frozen=True)
class PilotModel:
    """A pilot model: parameters, linear channels and optional non-LTI terms (module text).

    Build extended models with :meth:`extended`; do not construct copies by hand."""

    name: str
    description: str
    parameters: tuple[Parameter, ...]
    channels: tuple[Channel, ...]
    nm: tuple[str, str] | None = ("omega_nm", "zeta_nm")  # H_nm's (omega, zeta) parameters; None: no H_nm
    visual_gains: tuple[VisualGain, ...] = ()  # time-varying factors on the visual output
    nonlinearities: tuple[OutputNonlinearity, ...] = ()  # static functions of u, in order
    effects: tuple[str, ...] = ()  # names of the effects that extended a preset into this model
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {p.name: i for i, p in enumerate(self.parameters)})
        if len(self.index) != len(self.parameters):
            names = [p.name for p in self.parameters]
            raise PilotsimError(f"model {self.name}: repeated parameter(s) "
                                f"{sorted({n for n in names if names.count(n) > 1})}")
        needed = {n for ch in self.channels for n in ch.param_names()} | set(self.nm or ())
        needed |= {n for term in self.visual_gains + self.nonlinearities for n in term.params}
        missing = needed - set(self.index)
        if missing:
            raise PilotsimError(f"model {self.name}: channels or terms use undeclared parameters {sorted(missing)}")

    # -- building models ----------------------------------------------------------------------
    def extended(self, effect: str, parameters: tuple[Parameter, ...] = (), *,
                 channels: tuple[Channel, ...] | None = None, visual_gains: tuple[VisualGain, ...] = (),
                 nonlinearities: tuple[OutputNonlinearity, ...] = (), description: str | None = None) -> "PilotModel":
        """This model extended by ``effect``: its ``parameters`` appended (a name the model has
        already is refused), ``channels`` in place of the model's where given (add one with
        ``model.channels + (new,)``), ``visual_gains`` and ``nonlinearities`` appended, named
        ``"<model>+<effect>"``."""
        taken = set(self.names) & {p.name for p in parameters}
        if taken:
            raise PilotsimError(f"effect {effect!r}: model {self.name!r} already has parameter(s) {sorted(taken)}")
        return dataclasses.replace(
            self, name=f"{self.name}+{effect}", description=description or f"{self.description}, + {effect}",
            parameters=self.parameters + tuple(parameters),
            channels=self.channels if channels is None else tuple(channels),
            visual_gains=self.visual_gains + tuple(visual_gains),
            nonlinearities=self.nonlinearities + tuple(nonlinearities), effects=self.effects + (effect,))

    def visual_channel(self) -> Channel | None:
        """The first channel on the tracking error ``e``, or None."""
        return next((ch for ch in self.channels if ch.input == "e"), None)

    def replace_channel(self, old: Channel, new: Channel) -> tuple[Channel, ...]:
        """The model's channels with ``old`` replaced by ``new`` (for :meth:`extended`'s ``channels``)."""
        if old not in self.channels:
            raise PilotsimError(f"model {self.name!r} has no channel {old!r}")
        return tuple(new if c is old or (c == old) else c for c in self.channels)

    def linear_part(self) -> "PilotModel":
        """The same model without its visual gains and output nonlinearities (LTI)."""
        if self.is_linear:
            return self
        return dataclasses.replace(self, visual_gains=(), nonlinearities=())

    # -- the non-LTI terms --------------------------------------------------------------------
    def visual_factor(self, tau: np.ndarray, theta: np.ndarray) -> np.ndarray | float:
        """The product of the visual gains at times ``tau`` (1.0 where there are none)."""
        out: np.ndarray | float = 1.0
        for g in self.visual_gains:
            out = out * g(tau, *_values(self, g.params, theta))
        return out

    def apply_nonlinearities(self, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """u passed through the output nonlinearities in order."""
        for f in self.nonlinearities:
            u = f(u, *_values(self, f.params, theta))
        return u

    # -- parameters ---------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        """The parameter names, in the order of theta's last axis."""
        return [p.name for p in self.parameters]

    @property
    def inputs(self) -> list[str]:
        """The signals the channels read (``e``, ``x``, ``ft``, ...), sorted."""
        return sorted({ch.input for ch in self.channels})

    @property
    def is_linear(self) -> bool:
        """True when u_hat is a linear time-invariant response to the inputs."""
        return not self.visual_gains and not self.nonlinearities

    @property
    def nominal(self) -> np.ndarray:
        """The nominal parameter vector (the simulation defaults)."""
        return np.array([p.value for p in self.parameters])

    @property
    def lower(self) -> np.ndarray:
        """The parameters' lower bounds, as a vector."""
        return np.array([p.lower for p in self.parameters])

    @property
    def upper(self) -> np.ndarray:
        """The parameters' upper bounds, as a vector."""
        return np.array([p.upper for p in self.parameters])

    def vector(self, values: Mapping[str, float] | None = None, check_bounds: bool = True) -> np.ndarray:
        """A parameter vector: the nominal values, overridden by ``values`` (names checked)."""
        theta = self.nominal.copy()
        for k, v in (values or {}).items():
            if k not in self.index:
                raise PilotsimError(f"model {self.name!r} has no parameter {k!r} (it has {', '.join(self.names)})")
            p = self.parameters[self.index[k]]
            v = float(v)
            if not np.isfinite(v):
                raise PilotsimError(f"parameter {k}={v} is not finite")
            if check_bounds and not (p.lower <= v <= p.upper):
                raise PilotsimError(f"parameter {k}={v:g} outside its bounds [{p.lower:g}, {p.upper:g}]")
            theta[self.index[k]] = v
        return theta

    def as_dict(self, theta: np.ndarray) -> dict[str, float]:
        """A parameter vector as ``{name: value}``."""
        return {n: float(v) for n, v in zip(self.names, np.asarray(theta))}

    # -- frequency responses ------------------------------------------------------------------
    def _nm(self, s: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """H_nm, omega_nm and the denominator s^2 + 2 zeta omega s + omega^2 (real arithmetic: s = j omega);
        a model without neuromuscular dynamics (``nm`` None) has H_nm = 1 (and None for the other two)."""
        if self.nm is None:
            return np.ones(theta.shape[:-1] + s.shape, complex), None, None
        w = theta[..., self.index[self.nm[0]], None]
        z = theta[..., self.index[self.nm[1]], None]
        om = s.imag
        den = np.empty(np.broadcast_shapes(w.shape, om.shape), complex)
        den.real = w * w - om * om
        den.imag = 2 * z * w * om
        mag2 = den.real**2 + den.imag**2
        h = np.empty_like(den)
        h.real = w * w * den.real / mag2
        h.imag = -w * w * den.imag / mag2
        return h, w, den

    def response(self, omega: np.ndarray, theta: np.ndarray) -> dict[str, np.ndarray]:
        """H_input(j omega) for each input signal; arrays of shape theta.shape[:-1] + omega.shape."""
        s = 1j * np.asarray(omega, float)
        theta = np.asarray(theta, float)
        hnm, _, _ = self._nm(s, theta)
        out: dict[str, np.ndarray] = {}
        for ch in self.channels:
            h = self._channel(ch, s, theta) * hnm
            out[ch.input] = out[ch.input] + h if ch.input in out else h
        return out

    def _channel(self, ch: Channel, s: np.ndarray, theta: np.ndarray, skip: str | None = None) -> np.ndarray:
        """The channel without H_nm; ``skip`` leaves out the factor of one parameter (for derivatives)."""

        def par(n: str) -> np.ndarray:
            return theta[..., self.index[n], None]

        h = delay_response(par(ch.delay), s.imag)
        h *= ch.sign * (par(ch.gain) if skip != ch.gain else 1.0)
        if ch.lead and skip != ch.lead:
            h = h * (1 + par(ch.lead) * s)
        if ch.lag and skip != ch.lag:
            h = h / (1 + par(ch.lag) * s)
        if ch.sensor:
            h = h * sensor_response(ch.sensor, s)
        if ch.lowpass:
            h = h * lowpass_response(par(ch.lowpass), s)[0]
        return h

    def jacobian(self, omega: np.ndarray, theta: np.ndarray) -> dict[str, np.ndarray]:
        """d H_input / d theta: arrays of shape theta.shape[:-1] + (n_params,) + omega.shape (analytic)."""
        s = 1j * np.asarray(omega, float)
        theta = np.asarray(theta, float)
        hnm, w, den = self._nm(s, theta)
        if self.nm is not None and w is not None and den is not None:
            z = theta[..., self.index[self.nm[1]], None]
            dlog_w = 2 / w - (2 * z * s + 2 * w) / den  # d log H_nm / d omega_nm
            dlog_z = -2 * w * s / den  # d log H_nm / d zeta_nm
        shape = theta.shape[:-1] + (len(self.parameters),) + s.shape
        out: dict[str, np.ndarray] = {}

        def par(n: str) -> np.ndarray:
            return theta[..., self.index[n], None]

        for ch in self.channels:
            jac = out.setdefault(ch.input, np.zeros(shape, complex))
            # core: everything but the gain and the lead, H_nm included
            core = delay_response(par(ch.delay), s.imag) * (ch.sign * hnm)
            if ch.lag:
                core = core / (1 + par(ch.lag) * s)
            if ch.sensor:
                core = core * sensor_response(ch.sensor, s)
            if ch.lowpass:
                lp, lp_den = lowpass_response(par(ch.lowpass), s)
                core = core * lp
            lead = (1 + par(ch.lead) * s) if ch.lead else 1.0
            d_gain = core * lead
            full = par(ch.gain) * d_gain
            jac[..., self.index[ch.gain], :] += d_gain
            if ch.lead:
                jac[..., self.index[ch.lead], :] += par(ch.gain) * s * core
            if ch.lag:
                jac[..., self.index[ch.lag], :] += -full * s / (1 + par(ch.lag) * s)
            jac[..., self.index[ch.delay], :] += -s * full
            if ch.lowpass:
                w_lp = par(ch.lowpass)
                jac[..., self.index[ch.lowpass], :] += full * (2 / w_lp - (2 * LOWPASS_ZETA * s + 2 * w_lp) / lp_den)
            if self.nm is not None:
                jac[..., self.index[self.nm[0]], :] += full * dlog_w
                jac[..., self.index[self.nm[1]], :] += full * dlog_z
        return out

    # -- time responses -----------------------------------------------------------------------
    def output(self, signals: Mapping[str, np.ndarray], fs: float, theta: np.ndarray) -> np.ndarray:
        """The model's u for given input traces (zero before the first sample), by FFT convolution."""
        missing = [k for k in self.inputs if k not in signals]
        if missing:
            raise PilotsimError(f"model {self.name!r} needs signal(s) {', '.join(missing)}")
        n = len(next(iter(signals.values())))
        nfft = fft_length(n)
        omega = rfft_omega(nfft, fs)
        resp = self.response(omega, theta)
        total = sum(resp[k] * np.fft.rfft(np.asarray(signals[k], float), nfft) for k in self.inputs)
        return np.fft.irfft(total, nfft)[..., :n]


# -- presets ----------------------------------------------------------------------------------
def _p(name: str, value: float, lower: float, upper: float, unit: str, description: str) -> Parameter:
    return Parameter(name, value, lower, upper, unit, description)


K_PV = _p("K_pv", 1.2, 0.0, 5.0, "-", "visual gain")
T_L = _p("T_L", 0.6, 0.0, 10.0, "s", "visual lead time constant")
T_I = _p("T_I", 0.5, 0.0, 10.0, "s", "visual lag time constant")
K_PM = _p("K_pm", 4.0, 0.0, 10.0, "-", "motion gain")
TAU_V = _p("tau_v", 0.25, 0.0, 1.0, "s", "visual time delay")
TAU_M = _p("tau_m", 0.2, 0.0, 1.0, "s", "motion time delay")
OMEGA_NM = _p("omega_nm", 11.5, 5.0, 20.0, "rad/s", "neuromuscular natural frequency")
ZETA_NM = _p("zeta_nm", 0.3, 0.0, 1.0, "-", "neuromuscular damping ratio")
# Visual-only models are used with controlled elements of any gain: a wider gain range.
K_PV_WIDE = _p("K_pv", 1.2, 0.0, 50.0, "-", "visual gain")

VISUAL = Channel("e", "K_pv", "tau_v", lead="T_L")
MOTION = Channel("x", "K_pm", "tau_m", sign=-1.0, sensor="scc")

PRESETS: dict[str, PilotModel] = {
    "pool2011": PilotModel(
        "pool2011", "Pool et al. 2011: visual K_pv(1+T_L s)e^{-tau_v s} and motion s^2 H_scc K_pm e^{-tau_m s}, "
        "shared H_nm", (K_PV, T_L, K_PM, TAU_V, TAU_M, OMEGA_NM, ZETA_NM), (VISUAL, MOTION)),
    "gain-delay": PilotModel(
        "gain-delay", "K_pv e^{-tau_v s}: a gain and a delay, no neuromuscular dynamics",
        (K_PV_WIDE, TAU_V), (Channel("e", "K_pv", "tau_v"),), nm=None),
    "visual-gain": PilotModel(
        "visual-gain", "K_pv e^{-tau_v s} H_nm", (K_PV_WIDE, TAU_V, OMEGA_NM, ZETA_NM),
        (Channel("e", "K_pv", "tau_v"),)),
    "visual-lead": PilotModel(
        "visual-lead", "K_pv (1 + T_L s) e^{-tau_v s} H_nm", (K_PV_WIDE, T_L, TAU_V, OMEGA_NM, ZETA_NM), (VISUAL,)),
    "visual-leadlag": PilotModel(
        "visual-leadlag", "K_pv (1 + T_L s)/(1 + T_I s) e^{-tau_v s} H_nm",
        (K_PV_WIDE, T_L, T_I, TAU_V, OMEGA_NM, ZETA_NM), (Channel("e", "K_pv", "tau_v", lead="T_L", lag="T_I"),)),
}


def get_model(name: str) -> PilotModel:
    """The preset ``name`` (a key of :data:`PRESETS`), or a one-line error listing the presets. A model
    with effects, ``base+effect``, is built by :func:`pilotsim.effects.build_model`."""
    try:
        return PRESETS[name]
    except KeyError:
        raise PilotsimError(f"unknown model {name!r} (available: {', '.join(PRESETS)})") from None
