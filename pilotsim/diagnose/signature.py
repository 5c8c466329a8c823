"""Calibrated tests of candidate effects: score tests along each effect's signatures.

An effect's *signature* at a probe point (a dict of its parameter values, see ``Effect.probes``) is
what adding the effect there changes in the base model's output, the other parameters held at
their fitted values:

    d = u_hat_extended(theta_base, probe) - u_hat_base(theta_base),

computed on the fitted model's own closed loop driven by ft and fd alone (:func:`noise_free`): the
measured e and x carry remnant fed back by the loop, and a direction built from them would
correlate with the residual when nothing is missing. The part of d that the base parameters cannot
mimic, weighted by the inverse of the remnant's spectrum (a generalised-least-squares score,
floored so that it cannot lean on bands where the remnant is nearly absent), tapered at the ends and
made orthogonal to the base Jacobian, is the direction h the residual r is tested along:

    z = h' r / sqrt(h' Sigma h).

With the effect absent, h' r is h' times the remnant, so z is standard normal for any colour and any
fixed h if Sigma is the remnant's (Toeplitz) covariance. Its spectrum is estimated from the residual
with the candidates' principal directions fitted out (a present effect does not inflate it), the
forcing lines left out (their floor is the neighbouring bins') and the power the fits removed put
back; Sigma being estimated, z is t-distributed with Satterthwaite degrees of freedom and is
mapped onto the normal scale.

A candidate's statistic is the largest z^2 over its probes. Both signs count: the signature is
the effect's first-order change at the base fit, and where the base model is badly wrong (it bends
its own parameters, such as a lightly damped neuromuscular peak, to mimic the missing effect) the
residual can lie on the far side of it; the refit, within the effect's physical bounds, then
decides whether the effect explains anything (pilotsim.diagnose). Where an effect has parameters
that only exist when it is present (a feedforward's delay, a motion delay, a saturation limit) the
statistic is a supremum, whose null distribution is not chi^2: it is drawn from the joint Gaussian of all
candidates' scores (their correlation is known). The same draws give the family-wise correction
for trying several candidates, the min-p adjustment (Westfall and Young), exact for correlated
candidates where Bonferroni over-corrects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.fft as sfft
from scipy import stats

from pilotsim.diagnose.discrepancy import sinusoid_bins
from pilotsim.effects import safe_call
from pilotsim.errors import PilotsimError
from pilotsim.hookspecs import Effect, EffectContext
from pilotsim.identify import Problem
from pilotsim.models import PilotModel
from pilotsim.records import DataRecord
from pilotsim.simulate import simulate_loop

if TYPE_CHECKING:
    from pilotsim.diagnose.refit import ModelFit

SMOOTH_HZ = 0.2  # half-width of the running mean that estimates the residual spectrum
WEIGHT_FLOOR = 1e-2  # the score's weighting 1/S is capped at 100 x its value at the spectrum's peak
N_DRAWS = 20000  # Monte Carlo draws of the joint null
MIN_NORM = 1e-8  # a signature smaller than this share of |u_hat| is no direction
MAX_FITTED = 8  # principal components of a candidate's directions fitted out before the spectrum is estimated


@dataclass
class Signatures:
    """One effect's signatures on a base fit: what it changes in the output at each probe."""

    effect: str
    probes: list[dict[str, float]]
    directions: np.ndarray  # (G, N) signatures over the window, one per probe


@dataclass(frozen=True)
class ScoreTest:
    """One candidate's calibrated score test: the largest squared score over its ``probes``
    (``statistic``), its marginal ``p_value`` and its family-wise ``p_adjusted`` (min-p over all
    candidates), the probe where the score is largest and its ``z``. A candidate without a usable
    direction (its signatures are what the base parameters can mimic) has statistic 0 and p 1.
    ``z_all``: every probe's z, where asked for."""

    effect: str
    statistic: float = 0.0
    p_value: float = 1.0
    p_adjusted: float = 1.0
    probes: int = 0
    best_probe: dict[str, float] | None = None
    z: float | None = None
    z_all: np.ndarray | None = field(default=None, repr=False)


def probes_of(effect: Effect, context: EffectContext) -> list[dict[str, float]]:
    """The effect's probe points; one at its parameters' nominal values if it names none (each call
    into the effect through :func:`pilotsim.effects.safe_call`)."""
    if hasattr(effect, "probes"):
        return [dict(p) for p in safe_call(effect, "probes", context)]
    return [{p.name: p.value for p in safe_call(effect, "parameters", context)}]


def noise_free(base: ModelFit, context: EffectContext) -> DataRecord | None:
    """The record with e and x replaced by the fitted base model's closed loop driven by ft and fd
    alone (no remnant): signals independent of the remnant, for directions that are too. None where
    the loop cannot be solved (unstable with these parameters)."""
    rec, problem = base.problem.record, base.problem
    model = base.model
    if not model.is_linear:
        model = model.linear_part()
    zero = np.zeros(rec.n)
    ft = rec.signal("ft") if rec.has("ft") else zero
    fd = rec.signal("fd") if rec.has("fd") else zero
    # a record taken as one period of a periodic run is simulated over two periods, the first as run-in
    periods = 2 if problem.initial == "periodic" else 1
    try:
        loop = simulate_loop(model, base.theta, context.controlled_element, context.stick_gain, np.tile(ft, periods),
                             np.tile(fd, periods), fs=rec.fs, noise=None, remnant_ratio=0.0,
                             window_samples=problem.nw)
    except PilotsimError:
        return None
    return rec.model_copy(update={"e": loop.e[-rec.n:], "x": loop.x[-rec.n:]})


def signatures(base: ModelFit, effect: Effect, extended: PilotModel, context: EffectContext,
               record: DataRecord | None = None) -> Signatures:
    """What the effect changes in the base fit's output at each of its probes, on ``record``
    (default: the fitted one; pass :func:`noise_free`'s for remnant-free directions). A failing
    call into the effect is a :class:`~pilotsim.errors.PluginFailure` naming it."""
    bp = base.problem
    record = record if record is not None else bp.record
    problem = Problem(record, extended, bp.window, bp.initial)
    values = {**base.model.as_dict(base.theta), **safe_call(effect, "neutral", context)}
    probes = probes_of(effect, context)
    thetas = []
    for probe in probes:
        th = extended.nominal.copy()
        for k, v in {**values, **probe}.items():
            th[extended.index[k]] = v
        thetas.append(np.clip(th, extended.lower, extended.upper))
    u0 = Problem(record, base.model, bp.window, bp.initial).predict(base.theta)
    return Signatures(effect.name, probes, problem.predict(np.array(thetas)) - u0)


def forcing_bins(problem: Problem) -> np.ndarray:
    """DFT bins (of the window) of the sinusoids in ft and fd, where the remnant floor is not seen."""
    rec = problem.record
    s = slice(problem.start, problem.n)
    out = [sinusoid_bins(rec.signal(k)[s]) for k in ("ft", "fd") if rec.has(k)]
    return np.unique(np.concatenate(out)) if out else np.array([], int)


# correlation of Hann-tapered periodogram ordinates j bins apart: |C(j)|^2, C(1) = -2/3, C(2) = 1/6
_HANN_POWER_CORR = {1: 4.0 / 9.0, 2: 1.0 / 36.0}


@dataclass
class Spectrum:
    """A smoothed-periodogram estimate of the remnant spectrum, and what its uncertainty needs."""

    S: np.ndarray  # the spectrum S(f) on the window's rfft grid
    valid: np.ndarray  # ordinates that entered the averages
    den: np.ndarray  # the effective count behind each average
    half_width: int  # half-width of the running mean, bins

    def _box(self, x: np.ndarray) -> np.ndarray:
        """Running sums of x over +-half_width bins (truncated at the ends)."""
        c = np.concatenate([[0.0], np.cumsum(x)])
        idx = np.arange(x.size)
        return c[np.clip(idx + self.half_width + 1, 0, x.size)] - c[np.clip(idx - self.half_width, 0, x.size)]

    def dof(self, H: np.ndarray) -> np.ndarray:
        """Satterthwaite degrees of freedom of the estimated variance h' Sigma h of each row of H:
        2 E[V]^2 / var(V), V a weighted sum of correlated, chi^2_2-distributed ordinates."""
        n = H.shape[-1]
        F2 = np.abs(sfft.rfft(H, axis=-1)) ** 2
        F2[:, 1:] *= 2.0
        if n % 2 == 0:
            F2[:, -1] /= 2.0
        a = F2 / n  # V ~ sum_f a_f S_f
        ratio = np.where(self.den > 0, 1.0 / np.where(self.den > 0, self.den, 1.0), 0.0)
        # V = sum_k c_k P_k: ordinate k enters the averages of the bins within h of it
        c = np.array([self._box(row * ratio) for row in a]) * self.valid
        cs = c * self.S
        var = np.sum(cs**2, axis=1)
        for j, rho in _HANN_POWER_CORR.items():
            var += 2 * rho * np.sum(cs[:, j:] * cs[:, :-j], axis=1)
        mean = np.sum(a * self.S, axis=1)
        return 2 * mean**2 / np.maximum(var, 1e-300)


def residual_spectrum(r: np.ndarray, fs: float, exclude: np.ndarray, fitted: np.ndarray | None = None) -> Spectrum:
    """The spectrum of the remnant behind the residual r, on r's DFT grid: a Hann-tapered
    periodogram (a white r of variance s^2 gives s^2), averaged over +-SMOOTH_HZ leaving out DC and
    the bins in ``exclude`` (the forcing lines: there the floor is the neighbouring bins').

    ``fitted``: orthonormal columns (N, q) that were fitted out of r. They took the remnant's power
    along them with them, locally in frequency: E P(f) = S(f) (1 - lev(f)), lev(f) the share of the
    fitted columns' energy at f; the average of P is divided by the average of 1 - lev."""
    n = r.size
    taper = np.hanning(n)
    norm = np.sum(taper**2)
    P = np.abs(sfft.rfft(r * taper)) ** 2 / norm
    keep = np.ones(P.size)
    if fitted is not None and fitted.size:
        lev = np.sum(np.abs(sfft.rfft(fitted.T * taper, axis=-1)) ** 2, axis=0) / norm
        keep = np.clip(1.0 - lev, 0.05, 1.0)
    valid = np.ones(P.size, bool)
    valid[0] = False
    valid[exclude[(exclude >= 0) & (exclude < P.size)]] = False
    est = Spectrum(P, valid, np.zeros(P.size), max(int(round(SMOOTH_HZ * n / fs)), 2))
    den = est._box(np.where(valid, keep, 0.0))
    S = np.where(den > 0, est._box(np.where(valid, P, 0.0)) / np.where(den > 0, den, 1.0), np.nan)
    S = np.where(np.isfinite(S), S, np.nanmean(S))
    est.S, est.den = np.maximum(S, 1e-12 * np.max(S)), den
    return est


def principal(D: np.ndarray, most: int = MAX_FITTED) -> np.ndarray:
    """Columns (N, k) spanning most of one candidate's directions D (rows): its principal
    components above 1e-3 of the largest, at most ``most``, for the residual spectrum's fitted-out
    basis. Enough for a present effect not to inflate the floor; all of a candidate's many
    directions (gain_adaptation's 68 steps and sigmoids, concentrated beside the forcing lines)
    would take the floor's degrees of freedom there with them."""
    if not len(D):
        return np.zeros((D.shape[-1], 0))
    U, sv, _ = np.linalg.svd(D.T, full_matrices=False)
    k = min(int(np.count_nonzero(sv > 1e-3 * sv[0])), most)
    return U[:, :k] * sv[:k]


def whiten(x: np.ndarray, S: np.ndarray) -> np.ndarray:
    """W x with W the circulant inverse of the covariance with spectrum S: rows of x over time."""
    n = x.shape[-1]
    return sfft.irfft(sfft.rfft(x, axis=-1) / S, n, axis=-1)


def weighted(D: np.ndarray, S: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Score directions h for signatures D (rows): D weighted by the inverse remnant spectrum
    (floored at WEIGHT_FLOOR of its peak), so that frequencies where the remnant is weak count
    more, tapered at the window's ends (a circulant weighting otherwise leaks through the edges
    into the band where the remnant is strong), and projected off the base Jacobian (orthonormal
    columns Q) so that h' r sees only the remnant. Any such h gives a valid test, because its
    variance is computed exactly for the Toeplitz covariance; the weighting only makes it sharper."""
    n = D.shape[-1]
    H = whiten(D, np.maximum(S, WEIGHT_FLOOR * np.max(S)))
    m = max(n // 20, 1)
    edge = 0.5 - 0.5 * np.cos(np.pi * np.arange(m) / m)
    taper = np.ones(n)
    taper[:m], taper[-m:] = edge, edge[::-1]
    H = H * taper
    return H - (H @ Q) @ Q.T


def covariance(H: np.ndarray, S: np.ndarray) -> np.ndarray:
    """h_i' Sigma h_j for the rows of H, Sigma the stationary (Toeplitz) covariance whose spectrum
    S is given on the rows' DFT grid: linear, not circular, correlations (zero padding)."""
    n = H.shape[-1]
    nfft = sfft.next_fast_len(2 * n)
    f_n, f_2 = np.arange(S.size) / n, np.arange(nfft // 2 + 1) / nfft
    S2 = np.interp(f_2, f_n, S)
    w = S2.copy()
    w[1:] *= 2.0
    if nfft % 2 == 0:
        w[-1] /= 2.0
    F = sfft.rfft(H, nfft, axis=-1)
    return np.real((F * w) @ np.conj(F).T) / nfft


@dataclass
class LRNull:
    """The null distribution of each candidate's refit likelihood ratio under the fitted base model
    with remnant of the residual's estimated colour, in its Gaussian (small-effect) limit:
    LR ~ max over probes of (d' n)^2 / (d' d J0), d the signature projected off the base Jacobian,
    n ~ N(0, Sigma). Drawn jointly for all candidates (as the score test's null), so the same draws
    give a family-wise (min-p) adjustment. See pilotsim.diagnose, "When the base model is far off"."""

    samples: dict[str, np.ndarray]  # effect -> sorted draws of its LR
    min_p: np.ndarray  # per draw, the smallest marginal p over the candidates

    def p(self, effect: str, lr: float) -> tuple[float, float]:
        """(marginal, family-wise adjusted) p of an observed LR."""
        srt = self.samples[effect]
        n = srt.size
        marginal = (n - np.searchsorted(srt, lr, side="left") + 1) / (n + 1)
        adjusted = (np.count_nonzero(self.min_p <= marginal) + 1) / (n + 1)
        return float(min(marginal, 1.0)), float(min(adjusted, 1.0))


@dataclass(frozen=True)
class ScoreTests:
    """The score test of every candidate, in the order given, and the joint null of their refits'
    likelihood ratios (:class:`LRNull`; it holds no candidate where none has a usable direction)."""

    tests: list[ScoreTest]
    lr_null: LRNull


def _free_jacobian(base: ModelFit, record: DataRecord | None) -> tuple[np.ndarray, np.ndarray]:
    """The base fit's residuals and its Jacobian on ``record`` (default: the fitted one) in the
    parameters the fit left free: one held at a bound is not free to mimic an effect (a delay at its
    lower bound cannot shorten further, which is what a lead does to first order)."""
    problem = base.problem
    r = problem.residuals(base.theta)
    J0 = (problem if record is None else Problem(record, base.model, problem.window, problem.initial)
          ).jacobian(base.theta)
    span = base.model.upper - base.model.lower
    free = ~((base.theta <= base.model.lower + 1e-6 * span) | (base.theta >= base.model.upper - 1e-6 * span))
    return r, J0[:, free]


def score_tests(base: ModelFit, candidates: list[Signatures], *, seed: int = 0, draws: int = N_DRAWS,
                return_z: bool = False, record: DataRecord | None = None) -> ScoreTests:
    """Each candidate's statistic, marginal p and family-wise adjusted p (see the module text), and
    the likelihood ratios' :class:`LRNull` drawn from the same stream after the scores' draws.
    ``record``: the one the signatures were computed on (its base-model Jacobian is projected out)."""
    problem = base.problem
    r, J0 = _free_jacobian(base, record)
    Q, _ = np.linalg.qr(J0)
    scale = float(np.sqrt(np.mean(problem.predict(base.theta) ** 2))) or 1.0
    rows: list[np.ndarray] = []
    owner: list[int] = []
    kept: list[np.ndarray] = []
    for ci, c in enumerate(candidates):
        D = c.directions - (c.directions @ Q) @ Q.T
        norms = np.sqrt(np.mean(D**2, axis=1))
        keep = np.flatnonzero(norms > MIN_NORM * scale)
        kept.append(keep)
        rows.extend(D[keep])
        owner.extend([ci] * keep.size)
    if not rows:  # no candidate has a direction: nothing to test, no likelihood ratio to calibrate
        return ScoreTests([ScoreTest(c.effect, probes=len(c.probes)) for c in candidates],
                          LRNull({}, np.ones(draws)))
    D = np.array(rows)
    owners = np.array(owner)
    # the remnant's spectrum from the residual with the candidates' directions fitted out too (a
    # present effect must not inflate it), allowing for the power the fits took along J0 and D
    basis, _ = np.linalg.qr(np.column_stack([Q] + [principal(D[owners == ci]) for ci in range(len(candidates))]))
    spectrum = residual_spectrum(r - basis @ (basis.T @ r), problem.fs, forcing_bins(problem), basis)
    H = weighted(D, spectrum.S, Q)
    V = covariance(H, spectrum.S)
    sd = np.sqrt(np.clip(np.diag(V), 1e-300, None))
    # the variance is estimated, so each score is t-distributed (Satterthwaite degrees of freedom,
    # small for narrow-band directions); mapped onto the normal scale it joins the Gaussian null
    t_score = (H @ r) / sd
    z = stats.norm.isf(stats.t.sf(t_score, spectrum.dof(H)))
    R = V / np.outer(sd, sd)
    w, U = np.linalg.eigh(R)
    L = U * np.sqrt(np.clip(w, 0.0, None))
    rng = np.random.default_rng(seed)
    Z = rng.standard_normal((draws, len(sd))) @ L.T
    members = [np.flatnonzero(owners == ci) for ci in range(len(candidates))]
    present = [ci for ci in range(len(candidates)) if members[ci].size]
    T_obs = {ci: float(np.max(z[members[ci]] ** 2)) for ci in present}
    T_null = {ci: np.max(Z[:, members[ci]] ** 2, axis=1) for ci in present}
    # marginal p of each draw, per candidate (for the min-p adjustment)
    p_null = []
    p_obs = {}
    for ci in present:
        srt = np.sort(T_null[ci])
        exceed = draws - np.searchsorted(srt, T_null[ci], side="left")
        p_null.append(exceed / draws)
        count = draws - np.searchsorted(srt, T_obs[ci], side="left")
        bound = members[ci].size * stats.chi2.sf(T_obs[ci], 1)  # Bonferroni over probes
        p_obs[ci] = float(min((count + 1) / (draws + 1), bound, 1.0))
    min_p = np.min(np.array(p_null), axis=0)
    m = len(present)
    lr_null = _lr_null(D, r, spectrum.S, members, present, candidates, rng, draws)
    out = [ScoreTest(c.effect, probes=len(c.probes)) for c in candidates]
    for ci in present:
        adj = (np.count_nonzero(min_p <= p_obs[ci]) + 1) / (draws + 1)
        best = members[ci][int(np.argmax(np.abs(z[members[ci]])))]
        probe = candidates[ci].probes[kept[ci][list(members[ci]).index(best)]]
        out[ci] = ScoreTest(candidates[ci].effect, statistic=T_obs[ci], p_value=p_obs[ci],
                            p_adjusted=float(min(adj, m * p_obs[ci], 1.0)), probes=len(candidates[ci].probes),
                            best_probe=probe, z=float(z[best]), z_all=z[members[ci]] if return_z else None)
    return ScoreTests(out, lr_null)


def _lr_null(D: np.ndarray, r: np.ndarray, S: np.ndarray, members: list[np.ndarray], present: list[int],
             candidates: list[Signatures], rng: np.random.Generator, draws: int) -> LRNull:
    """Draws of the likelihood ratios' joint null in the Gaussian limit (see :class:`LRNull`)."""
    J0 = float(np.mean(r**2))
    V = covariance(D, S)
    dd = np.sum(D**2, axis=1)
    var = np.clip(np.diag(V), 1e-300, None)
    scale = var / (dd * J0)  # LR_g = scale_g z_g^2, z_g standard normal, correlated as R
    R = V / np.sqrt(np.outer(var, var))
    w, U = np.linalg.eigh(R)
    Z = rng.standard_normal((draws, len(var))) @ (U * np.sqrt(np.clip(w, 0.0, None))).T
    samples, p_null = {}, []
    for ci in present:
        lr = np.max(scale[members[ci]] * Z[:, members[ci]] ** 2, axis=1)
        srt = np.sort(lr)
        samples[candidates[ci].effect] = srt
        p_null.append((draws - np.searchsorted(srt, lr, side="left")) / draws)
    return LRNull(samples, np.min(np.array(p_null), axis=0) if p_null else np.ones(draws))


def beyond_test(base: ModelFit, general: Signatures, special: Signatures, lr: float, *, seed: int = 0,
                draws: int = N_DRAWS, record: DataRecord | None = None) -> float:
    """The p of how much better an effect fits than one it generalises: ``lr`` = N (J_special -
    J_general) / J_base from the two refits of ``base``, against its null where the special effect
    is what the data have, in the Gaussian limit of :class:`LRNull`: max over the general effect's
    probes of (d' n)^2 / (d' d J_base), d its signatures projected off the base Jacobian and off the
    special effect's signatures, n ~ N(0, Sigma) with the residual's estimated colour. (A score test
    at the special effect's refit cannot see it where that refit bends the base parameters to mimic
    the general effect.) ``record``: the one the signatures were computed on, as :func:`score_tests`'s."""
    problem = base.problem
    r, J0 = _free_jacobian(base, record)
    Q, _ = np.linalg.qr(np.column_stack([J0, special.directions.T]))
    D = general.directions - (general.directions @ Q) @ Q.T
    scale = float(np.sqrt(np.mean(problem.predict(base.theta) ** 2))) or 1.0
    D = D[np.sqrt(np.mean(D**2, axis=1)) > MIN_NORM * scale]
    if not D.size:  # the general effect adds no direction: it cannot be told apart
        return 1.0
    basis, _ = np.linalg.qr(np.column_stack([Q, principal(D)]))
    spectrum = residual_spectrum(r - basis @ (basis.T @ r), problem.fs, forcing_bins(problem), basis)
    null = _lr_null(D, r, spectrum.S, [np.arange(len(D))], [0], [general], np.random.default_rng(seed), draws)
    return null.p(general.effect, lr)[0]
