"""The pilot model's output as a function of parameters that change over time, in the form the
tracker's Kalman filter needs.

Every channel's gain enters the model's output linearly, every other parameter (delays, lead and
lag time constants, neuromuscular frequency and damping) through the channel's dynamics. With the
dynamic parameters phi close to a reference phi0 (the time-invariant fit of the same record):

    u_hat(t) = y_0(t) + sum_j D_0j(t) dphi_j(t)
               + sum_g K_g(t) [y_g(t) + sum_j D_gj(t) dphi_j(t)],      dphi = phi(t) - phi0

y_g is the output per unit gain of the channels with gain g, driven by the measured inputs and
with the dynamics at phi0, D_gj its derivative in phi_j (the evaluator's analytic
frequency-response derivatives), y_0 and D_0j the same for the channels whose gain is not tracked.
The gains are exact (bilinear, not linearised), the dynamics to first order around the reference:
this is the simulator's definition of a scheduled gain (the gain multiplies the channel's output,
:mod:`pilotsim.timevarying`), and for a lead T_L, on which the output depends linearly, exact too.

The signals are the *basis*: the columns B of one matrix over the window; the model's output at a
state theta is B c(theta) and its Jacobian B C(theta), with c and C built from theta here
(:meth:`Basis.coefficients`). The filter then needs only the moments B^T B of short blocks of
samples (:func:`block_moments`), whatever the number of samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pilotsim.identify.problem import Problem


@dataclass(frozen=True)
class Basis:
    """The basis signals of a linearised model (module text) and how the state maps onto them.

    ``signals``: (N, m) over the window, the last column the measured u. ``names``: the tracked
    parameters (the state, in order), ``reference``: the state's reference values (gains at the
    time-invariant fit too; only the dynamic ones enter dphi). The index arrays say which column is
    which: ``gain_col[g]`` the column of y_g for state gain g, ``const_col`` that of y_0 (-1: none),
    and for each derivative column ``d_col[k]`` its dynamic state ``d_phi[k]`` and its gain state
    ``d_gain[k]`` (-1: the untracked channels')."""

    signals: np.ndarray
    names: tuple[str, ...]
    reference: np.ndarray
    gain_state: np.ndarray
    gain_col: np.ndarray
    const_col: int
    d_col: np.ndarray
    d_phi: np.ndarray
    d_gain: np.ndarray

    @property
    def n_columns(self) -> int:
        """Basis columns, u excluded."""
        return self.signals.shape[1] - 1

    def coefficients(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(c, C) at state theta: u_hat = B c, d u_hat / d theta = B C (B without the u column)."""
        m, n = self.n_columns, len(self.names)
        c = np.zeros(m)
        C = np.zeros((m, n))
        dphi = theta - self.reference
        if self.const_col >= 0:
            c[self.const_col] = 1.0
        c[self.gain_col] = theta[self.gain_state]
        C[self.gain_col, self.gain_state] = 1.0
        k_of = np.where(self.d_gain >= 0, theta[np.maximum(self.d_gain, 0)], 1.0)
        c[self.d_col] = k_of * dphi[self.d_phi]
        C[self.d_col, self.d_phi] = k_of
        tracked = self.d_gain >= 0
        C[self.d_col[tracked], self.d_gain[tracked]] = dphi[self.d_phi[tracked]]
        return c, C

    def predict(self, theta: np.ndarray) -> np.ndarray:
        """u_hat over the window with the state ``theta`` at every sample (one row per sample also
        accepted: shape (N, n))."""
        theta = np.asarray(theta, float)
        if theta.ndim == 1:
            return self.signals[:, :-1] @ self.coefficients(theta)[0]
        out = np.zeros(theta.shape[0])
        B = self.signals[:, :-1]
        if self.const_col >= 0:
            out += B[:, self.const_col]
        out += np.sum(B[:, self.gain_col] * theta[:, self.gain_state], axis=1)
        dphi = theta - self.reference
        k_of = np.where(self.d_gain >= 0, theta[:, np.maximum(self.d_gain, 0)], 1.0)
        out += np.sum(B[:, self.d_col] * k_of * dphi[:, self.d_phi], axis=1)
        return out


def basis(problem: Problem, theta0: np.ndarray, tracked: list[str]) -> Basis:
    """The basis of ``problem``'s linear model around its parameters ``theta0`` (module text), for
    the ``tracked`` parameters (names of the model's); the others stay at theta0."""
    model = problem.model
    idx = model.index
    gains = list(dict.fromkeys(ch.gain for ch in model.channels))
    tg = [g for g in gains if g in tracked]
    dyn = [n for n in tracked if n not in gains]
    thetas = []
    base = np.array(theta0, float)
    const = base.copy()
    for g in tg:
        const[idx[g]] = 0.0
    has_const = any(g not in tracked for g in gains)
    if has_const:
        thetas.append(const)
    for g in tg:
        th = const.copy()
        for other in gains:
            th[idx[other]] = 0.0
        th[idx[g]] = 1.0
        thetas.append(th)
    th = np.stack(thetas)
    y = np.asarray(problem.predict(th), float)  # (G', N)
    rows = np.asarray(problem.jacobian_rows(th), float) if dyn else np.zeros((len(th), 0, problem.nw))
    cols = [y[i] for i in range(len(th))]
    state = {n: i for i, n in enumerate(tracked)}
    const_col = 0 if has_const else -1
    gain_col = np.arange(len(tg)) + (1 if has_const else 0)
    gain_state = np.array([state[g] for g in tg], int)
    d_col, d_phi, d_gain = [], [], []
    owners = ([-1] if has_const else []) + [state[g] for g in tg]
    for i, owner in enumerate(owners):
        for n in dyn:
            row = rows[i, idx[n]]
            if not np.any(row):
                continue  # this channel does not depend on n
            d_col.append(len(cols))
            d_phi.append(state[n])
            d_gain.append(owner)
            cols.append(row)
    cols.append(np.asarray(problem.u, float))
    ref = np.array([base[idx[n]] for n in tracked])
    return Basis(np.stack(cols, axis=1), tuple(tracked), ref, gain_state, gain_col, const_col,
                 np.array(d_col, int), np.array(d_phi, int), np.array(d_gain, int))


def block_moments(signals: np.ndarray, block: int) -> np.ndarray:
    """B_b^T B_b of consecutive blocks of ``block`` samples: (n_blocks, m, m); a last, shorter
    block is dropped (fewer than ``block`` samples)."""
    nb = signals.shape[0] // block
    S = signals[:nb * block].reshape(nb, block, -1)
    return np.einsum("bki,bkj->bij", S, S)
