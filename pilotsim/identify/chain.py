"""A non-LTI model's output and its Jacobian by the chain rule, for fits that evaluate it many times.

A model with visual gains or output nonlinearities (:mod:`pilotsim.models`) predicts

    u_hat = F(g(tau) v + o),

v the output of its visual (``e``) channels, o that of the others (both linear time-invariant), g
the product of its visual gains (a function of time in the window) and F its output
nonlinearities in order. :class:`ChainRule` evaluates v and o through
:class:`~pilotsim.identify.evaluator.LinearEvaluator` (its analytic derivatives), and the Jacobian as

    d u_hat / d theta_i = F'(pre) (g dv/dtheta_i + do/dtheta_i + v dg/dtheta_i) + dF/dtheta_i,

pre = g v + o. g and F are the effects' own functions, of which nothing but their values is known:
their derivatives are central differences of those functions alone, sample by sample (no model
evaluation, no FFT), with the steps of ``Problem``'s central differences of the whole output
(1e-6 of the parameter, of its range or of |pre|). Where F has a kink (a limit, a dead band) its
derivative there is the difference quotient across it, as in the whole-output differences.

This is opt-in (``Problem(..., jacobian="chain")``): the same derivatives as central differences of
the whole output to the differences' own error (about 1e-9 relative: a test checks it), at the cost
of about one model evaluation instead of two per parameter. The identify estimators keep the
differences (their numbers stay as they were); ``pilotsim.diagnose`` refits with the chain rule.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import numpy as np

from pilotsim.identify.evaluator import LinearEvaluator
from pilotsim.models import PilotModel

STEP = 1e-6  # relative step of the central differences of g and F (as Problem's of the whole output)
STEP2 = 1e-4  # relative step of g's second differences (rounding about 1e-16 / STEP2^2 of g)

ToTime = Callable[[np.ndarray], np.ndarray]
# with visual gains: (g, v, dv/dtheta as rows or None without visual channels, {i: dg/dtheta_i})
_GainParts = tuple[np.ndarray, "np.ndarray | float", "np.ndarray | None", dict[int, np.ndarray]]


def _channels_model(model: PilotModel, visual: bool) -> PilotModel | None:
    """The model's LTI part with only its visual (``e``) channels, or only its others; None where
    it has none of them. Every parameter is kept, so the evaluators' rows line up with theta."""
    lin = model.linear_part()
    channels = tuple(ch for ch in lin.channels if (ch.input == "e") == visual)
    return dataclasses.replace(lin, channels=channels) if channels else None


class ChainRule:
    """u_hat and d u_hat / d theta of a non-LTI model on one problem's grid (see the module text).

    ``omega`` and ``spectra`` are the problem's rfft grid and input spectra, ``tau`` the window's
    time as a fraction of its length (``Problem.tau``); ``to_time`` turns a spectrum on the grid
    into the window's samples (``Problem.to_time``)."""

    def __init__(self, model: PilotModel, omega: np.ndarray, spectra: Mapping[str, np.ndarray],
                 tau: np.ndarray) -> None:
        self.model = model
        self.tau = tau
        if model.visual_gains:  # g multiplies the visual channels only: v and o apart
            parts = [_channels_model(model, True), _channels_model(model, False)]
        else:  # pre is the whole LTI output
            parts = [model.linear_part(), None]
        self._visual, self._other = (None if m is None else LinearEvaluator(m, omega, spectra) for m in parts)
        span = model.upper - model.lower
        self._span = span
        terms = model.visual_gains + model.nonlinearities
        self._gain_params = sorted({model.index[n] for g in model.visual_gains for n in g.params})
        self._output_params = sorted({model.index[n] for f in model.nonlinearities for n in f.params})
        self._terms = bool(terms)

    def _steps(self, theta: np.ndarray, i: int) -> np.ndarray:
        """Central-difference steps of parameter i, shape theta.shape[:-1] + (1,)."""
        return STEP * np.maximum(np.maximum(np.abs(theta[..., i, None]), 1e-3 * self._span[i]), 1e-8)

    def _gain(self, theta: np.ndarray) -> np.ndarray | float:
        return self.model.visual_factor(self.tau, theta)

    def _parts(self, theta: np.ndarray, to_time: ToTime) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(v, o) over the window; g v + o without visual gains is v alone (o = 0)."""
        v = to_time(self._visual.spectrum(theta)) if self._visual is not None else 0.0
        o = to_time(self._other.spectrum(theta)) if self._other is not None else 0.0
        return v, o

    def predict(self, theta: np.ndarray, to_time: ToTime) -> np.ndarray:
        """u_hat over the window for theta of shape (p,) or (P, p)."""
        v, o = self._parts(theta, to_time)
        pre = v * self._gain(theta) + o if self.model.visual_gains else v
        return self.model.apply_nonlinearities(np.asarray(pre, float), theta)

    def jacobian_rows(self, theta: np.ndarray, to_time: ToTime) -> np.ndarray:
        """d u_hat / d theta as rows, shape theta.shape[:-1] + (p, N)."""
        return self._derivatives(np.asarray(theta, float), to_time)[0]

    def jacobian_rows_and_curvature(self, theta: np.ndarray, r: np.ndarray, to_time: ToTime,
                                    weights: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(``jacobian_rows(theta)``, sum_t r_t d^2 u_hat_t / d theta d theta^T) for one theta and its
        window residuals r, the second as ``Problem.curvature`` gives it for an LTI model: the
        term Gauss-Newton leaves out of the cost's Hessian. ``weights(x)`` is the spectral weight
        of a window signal x for ``LinearEvaluator.curvature`` (``Problem``'s).

        With pre = g v + o and F' = dF/dpre, the terms kept are F' (g d^2 v + d^2 o), the cross
        terms F' (dg/dtheta_k dv/dtheta_j + ...) and F' v d^2 g/dtheta_k dtheta_j (g's second
        differences, :meth:`_gain_curvature`; a sigmoid's midpoint and rate need them): exact where F
        is piecewise linear (a limit, a dead band: F'' = 0 between its kinks), as every built-in
        effect is; for other effects F'' is left out (the solver's Hessian is then partly
        Gauss-Newton, which it tolerates: its steps are checked against the cost)."""
        theta = np.asarray(theta, float)
        if theta.ndim != 1:
            raise ValueError("curvature: one parameter vector at a time")
        rows, pre, slope, parts = self._derivatives(theta, to_time)
        w = r * slope if slope is not None else r
        if parts is None:  # no visual gains: pre is the whole LTI output (self._visual)
            assert self._visual is not None
            return rows, self._visual.curvature(theta, weights(w))
        g, v, visual_rows, gain_rows = parts
        out = np.zeros((theta.size, theta.size))
        if self._visual is not None:
            out += self._visual.curvature(theta, weights(w * g))
        if self._other is not None:
            out += self._other.curvature(theta, weights(w))
        for i, dg in gain_rows.items():  # sum_t w_t dg_t/dtheta_i dv_t/dtheta_j, both ways round
            if visual_rows is not None:
                c = visual_rows @ (w * dg)
                out[i, :] += c
                out[:, i] += c
        wv = w * v
        for a, i in enumerate(self._gain_params):  # sum_t w_t v_t d^2 g_t / dtheta_i dtheta_j
            for j in self._gain_params[a:]:
                c2 = float(wv @ self._gain_curvature(theta, i, j))
                out[i, j] += c2
                if j != i:
                    out[j, i] += c2
        return rows, out

    def _gain_curvature(self, theta: np.ndarray, i: int, j: int) -> np.ndarray:
        """d^2 g / dtheta_i dtheta_j over the window by central second differences of g alone, at steps
        STEP2 of the parameters' scale (zero to rounding where g is linear in them, as a drift)."""
        hi = STEP2 / STEP * self._steps(theta, i)[0]
        hj = STEP2 / STEP * self._steps(theta, j)[0]

        def g(di: float, dj: float) -> np.ndarray:
            th = theta.copy()
            th[i] += di
            th[j] += dj
            return np.asarray(self._gain(th), float)

        if i == j:
            return (g(hi, 0.0) - 2 * g(0.0, 0.0) + g(-hi, 0.0)) / hi**2
        return (g(hi, hj) - g(hi, -hj) - g(-hi, hj) + g(-hi, -hj)) / (4 * hi * hj)

    def _derivatives(self, theta: np.ndarray, to_time: ToTime) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, _GainParts | None]:
        """(the Jacobian rows, pre, F'(pre) or None, and with visual gains (g, v, dv/dtheta rows,
        {i: dg/dtheta_i}))."""
        model = self.model
        parts = None
        if model.visual_gains:
            g = np.asarray(self._gain(theta), float)
            g_rows = g[..., None, :]
            v = to_time(self._visual.spectrum(theta)) if self._visual is not None else 0.0
            visual_rows = to_time(self._visual.jacobian(theta)) if self._visual is not None else None
            rows = visual_rows * g_rows if visual_rows is not None else 0.0
            o: np.ndarray | float = 0.0
            if self._other is not None:
                o = to_time(self._other.spectrum(theta))
                rows = rows + to_time(self._other.jacobian(theta))
            pre = np.asarray(v * g + o, float)
            rows = np.array(np.broadcast_to(rows, theta.shape[:-1] + (theta.shape[-1], pre.shape[-1])))
            gain_rows: dict[int, np.ndarray] = {}
            for i in self._gain_params:  # v dg/dtheta_i
                h = self._steps(theta, i)
                up, dn = theta.copy(), theta.copy()
                up[..., i] += h[..., 0]
                dn[..., i] -= h[..., 0]
                gain_rows[i] = (self._gain(up) - self._gain(dn)) / (2 * h)
                rows[..., i, :] += v * gain_rows[i]
            parts = (g, v, visual_rows, gain_rows)
        else:
            assert self._visual is not None  # the whole LTI part: every model has channels
            pre = to_time(self._visual.spectrum(theta))
            rows = to_time(self._visual.jacobian(theta))
        if not model.nonlinearities:
            return rows, pre, None, parts
        # F'(pre): central differences of F alone, step 1e-6 of the largest |pre| (of each row)
        h_u = STEP * np.maximum(np.max(np.abs(pre), axis=-1, keepdims=True), 1e-300)
        slope = (model.apply_nonlinearities(pre + h_u, theta) - model.apply_nonlinearities(pre - h_u, theta)) / (2 * h_u)
        rows = rows * slope[..., None, :]
        for i in self._output_params:  # dF/dtheta_i at fixed pre
            h = self._steps(theta, i)
            up, dn = theta.copy(), theta.copy()
            up[..., i] += h[..., 0]
            dn[..., i] -= h[..., 0]
            rows[..., i, :] += (model.apply_nonlinearities(pre, up) - model.apply_nonlinearities(pre, dn)) / (2 * h)
        return rows, pre, slope, parts


__all__ = ["STEP", "STEP2", "ChainRule"]
