"""Experiment design: the predicted accuracy of output-error identification in the closed loop.

For a condition (target, disturbance, run settings) and a linear pilot model with true parameters
theta_0, the output-error estimate theta_hat minimises sum_t (u_t - u_hat_t(theta))^2 over the
measurement window (N samples). At theta_0 the residual is the remnant itself, eps_t = n_t, and

    theta_hat - theta_0 ~ R^{-1} sum_t psi_t n_t,      psi_t = d u_hat_t / d theta,

with psi_t = psi_d,t + psi_n,t: the part driven by the forcing functions (deterministic) and the part
driven by the remnant that the loop feeds back into e and x (errors in variables). The remnant is
unit white noise w through the loop's filters, so every quantity is a spectrum:

    n   = B w,     B(w)   = K_n / (1 + T_n s)^4
    e_n = S_e B w, x_n = S_x B w,  S_x = K_du / D', S_e = -S_x   (D' = 1/H_c - K_du G, simulate.py)
    psi_n = A w,   A_i(w) = (dH_e/dtheta_i S_e + dH_x/dtheta_i S_x) B

and (Gaussian remnant, Isserlis' theorem; sums over lags tau as sums over the frequency grid)

    R = J_d^T J_d + N C_AA(0)                                   (E of the normal matrix)
    Q = J_d^T Sigma_n J_d + N sum_tau [C_AA(tau) gamma_n(tau) + C_An(tau) C_nA(tau)]
    cov(theta_hat) = R^{-1} Q R^{-1}                            (sandwich: n is coloured)
    bias ~ R^{-1} N C_An(0)                                     (first order; the loop's correlation)

J_d is the exact Jacobian of the noise-free run (the ``Problem`` of identify), Sigma_n the
remnant's Toeplitz covariance, gamma_n its autocovariance, C_XY(tau) = E X_{t+tau} Y_t. K_n is set
as simulate sets it (var(n)/var(u) = remnant_ratio over the window), with expected variances.
See docs/design.md.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np
import scipy.fft as sfft
from pydantic import BaseModel, ConfigDict

from pilotsim.errors import PilotsimError

HESSIAN = True
COND_LIMIT = 1e8  # condition number of the scaled information matrix above which a condition is flagged
REL_STD_LIMIT = 1.0  # a predicted std above 100 % of the true value: a linearised prediction means nothing


class ParameterPrediction(BaseModel):
    model_config = ConfigDict(extra="forbid")
    true: float
    std: float
    std_pct: float
    std_white: float  # the white-residual Cramer-Rao bound, for comparison
    bias: float  # first-order bias of output error in the closed loop
    bias_pct: float


class ConditionPrediction(BaseModel):
    """The predicted accuracy of one condition (see the module docstring for what is computed)."""

    model_config = ConfigDict(extra="forbid")
    identifiable: bool
    condition_number: float
    reason: str | None
    parameters: dict[str, ParameterPrediction]
    mean_rel_std_pct: float
    target_variance: float  # deg^2 over the measurement window
    disturbance_variance: float  # deg^2 over the measurement window
    remnant_gain: float
    seconds: float
    definition: dict[str, Any] | None = None  # the condition's target, disturbance and run overrides


class Design(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model: str
    conditions: dict[str, ConditionPrediction]


def _spectrum_sum(f: np.ndarray, nfft: int) -> np.ndarray:
    """sum over the full FFT grid of a Hermitian spectrum given on the rfft half grid, / nfft."""
    w = np.full(f.shape[-1], 2.0)
    w[0] = 1.0
    if nfft % 2 == 0:
        w[-1] = 1.0
    return np.real(f @ w) / nfft if f.ndim == 1 else np.real(f @ w) / nfft


def predict_run(run, model=None, seconds_start: float | None = None) -> ConditionPrediction:
    """The predicted covariance of output-error estimates for one RunConfig (true parameters: run.params)."""
    from pilotsim.forcing import create
    from pilotsim.identify.problem import Problem
    from pilotsim.models import fft_length, rfft_omega
    from pilotsim.plant import parse_controlled_element
    from pilotsim.records import DataRecord
    from pilotsim.simulate import (REMNANT_ORDER, _closed_loop, analytic_spectrum, build_model, forcing_context,
                                   simulate_loop)

    t0 = time.perf_counter() if seconds_start is None else seconds_start
    ce = parse_controlled_element(run.controlled_element)
    model = model or build_model(run, ce)
    if not model.is_linear:
        raise PilotsimError(f"design needs a linear model; {model.name!r} has a drift or saturation")
    theta = model.vector(run.params)
    ctx = forcing_context(run, ce)
    n = int(round(run.duration * run.fs))
    nw = int(round(run.measurement_window * run.fs))
    t = np.arange(n) / run.fs
    target = create(run.target.name, run.target.params)
    disturbance = create(run.disturbance.name, run.disturbance.params)
    ft = np.asarray(target.signal(t, ctx), float)
    fd = np.asarray(disturbance.signal(t, ctx), float)
    for what, sig in (("target", ft), ("disturbance", fd)):
        if sig.shape != t.shape or not np.all(np.isfinite(sig)):
            raise PilotsimError(f"the {what} forcing function returned a signal of the wrong shape or non-finite")
    det = simulate_loop(model, theta, ce, run.stick_gain, ft, fd, run.fs, None, 0.0, nw,
                        ft_spectrum=analytic_spectrum(target, ctx))
    ud = det.u[-nw:]
    vd = float(np.var(ud))
    if not vd > 0:
        raise PilotsimError("the forcing functions do not excite the loop (the pilot's noise-free output is zero): "
                            "no parameter can be identified")

    # Remnant: per unit-variance white sample, as simulate draws it.
    nfft = fft_length(n)
    omega = rfft_omega(nfft, run.fs)
    s = 1j * omega
    f, g, r, d = _closed_loop(model, theta, ce, run.stick_gain, omega)
    h_rem = 1.0 / (1 + run.remnant_time_constant * s) ** REMNANT_ORDER
    sx = run.stick_gain / d  # n -> x
    su = r / d  # n -> u
    vn1 = float(_spectrum_sum(np.abs(h_rem) ** 2, nfft))
    vu1 = float(_spectrum_sum(np.abs(su * h_rem) ** 2, nfft))
    ratio = run.remnant_ratio
    if ratio <= 0:
        raise PilotsimError("design needs a remnant (remnant_ratio > 0): without noise every design is exact")
    a = vn1 - ratio * vu1
    if a <= 0:
        raise PilotsimError(f"remnant ratio {ratio:g} cannot be reached in this loop")
    gain = math.sqrt(ratio * vd / a)
    B = gain * h_rem
    inputs = {"e": -sx * B, "x": sx * B, "ft": np.zeros_like(B)}

    # Deterministic part: the exact Jacobian of the noise-free record (zero initial conditions, as simulated).
    record = DataRecord(t=t, ft=ft, fd=fd, e=det.e, x=det.x, u=det.u, metadata={"measurement_window": nw / run.fs})
    problem = Problem(record, model, initial="zero")
    jd = problem.jacobian(theta)  # (N, p)
    p = jd.shape[1]
    L = sfft.next_fast_len(2 * nw)
    JF = sfft.rfft(jd, L, axis=0)  # (L/2+1, p)
    omega_l = rfft_omega(L, run.fs)
    phi_l = np.abs(gain / (1 + run.remnant_time_constant * 1j * omega_l) ** REMNANT_ORDER) ** 2
    weights = np.full(omega_l.size, 2.0)
    weights[0] = 1.0
    if L % 2 == 0:
        weights[-1] = 1.0
    q_det = np.real((np.conj(JF) * (phi_l * weights)[:, None]).T @ JF) / L
    r_det = jd.T @ jd

    # Remnant-driven regressors: A_i = sum_k dH_k/dtheta_i S_k B.
    jac = model.jacobian(omega, theta)  # input -> (p, m)
    A = sum(jac[k] * inputs[k][None, :] for k in model.inputs)
    full = np.full(omega.size, 2.0)
    full[0] = 1.0
    if nfft % 2 == 0:
        full[-1] = 1.0
    phi_n = np.abs(B) ** 2
    r_nn = nw * np.real((A * full) @ np.conj(A).T) / nfft
    q_nn = nw * (np.real((A * (phi_n * full)) @ np.conj(A).T) + np.real((A * (np.conj(B) ** 2 * full)) @ A.T)) / nfft
    m_an = nw * np.real((A * np.conj(B)[None, :] * full).sum(axis=1)) / nfft

    # The Hessian's residual term E[sum_t n_t d^2 u_hat_t / dtheta^2]: only its remnant-driven part has a mean.
    hess = np.zeros((p, p))
    if HESSIAN:
        for j in range(p):
            h = 1e-6 * max(abs(theta[j]), 1e-3)
            up, dn = theta.copy(), theta.copy()
            up[j] += h
            dn[j] -= h
            ju, jdn = model.jacobian(omega, up), model.jacobian(omega, dn)
            A2 = sum((ju[k] - jdn[k]) / (2 * h) * inputs[k][None, :] for k in model.inputs)  # (p, m): d A_i / d theta_j
            hess[:, j] = nw * np.real((A2 * np.conj(B)[None, :] * full).sum(axis=1)) / nfft
        hess = (hess + hess.T) / 2
    info = r_det + r_nn - hess
    q = q_det + q_nn
    scale = np.sqrt(np.diag(info))
    names = model.names
    if not np.any(scale > 0):
        raise PilotsimError("no model parameter can be identified from this condition (the model's output does "
                            "not depend on any parameter for these inputs)")
    if not np.all(scale > 0):
        zero = [names[i] for i in range(p) if not scale[i] > 0]
        reason = f"the data carry no information on {', '.join(zero)}"
        cond = math.inf
        cov = np.full((p, p), np.nan)
        bias = np.full(p, np.nan)
        white = np.full(p, np.nan)
    else:
        norm = info / np.outer(scale, scale)
        cond = float(np.linalg.cond(norm))
        inv = np.linalg.pinv(info)
        cov = inv @ q @ inv
        bias = inv @ m_an
        s2 = float(_spectrum_sum(phi_n, nfft))  # var(n)
        white = np.sqrt(np.maximum(np.diag(np.linalg.pinv(r_det)) * s2, 0))
        reason = None
    std = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    rel = std / np.abs(theta)
    resp_inputs = set(model.inputs)
    if reason is None and {"e", "x"} <= resp_inputs and float(np.var(ft[-nw:])) == 0.0:
        reason = ("the target is zero, so e = -x: the visual and motion channels see the same signal and only "
                  "their sum is identifiable")
    if reason is None and cond > COND_LIMIT:
        reason = f"the information matrix is nearly singular (condition number {cond:.3g} > {COND_LIMIT:g})"
    if reason is None and np.nanmax(rel) > REL_STD_LIMIT:
        worst = names[int(np.nanargmax(rel))]
        reason = f"the predicted std of {worst} is {100 * np.nanmax(rel):.0f} % of its value: not identifiable"
    params = {k: ParameterPrediction(true=float(theta[i]), std=float(std[i]), std_pct=float(100 * rel[i]),
                                     std_white=float(white[i]), bias=float(bias[i]),
                                     bias_pct=float(100 * bias[i] / abs(theta[i])))
              for i, k in enumerate(names)}
    deg2 = (180 / math.pi) ** 2
    return ConditionPrediction(identifiable=reason is None, condition_number=cond, reason=reason, parameters=params,
                               mean_rel_std_pct=float(100 * np.mean(rel)),
                               target_variance=float(np.var(ft[-nw:]) * deg2),
                               disturbance_variance=float(np.var(fd[-nw:]) * deg2),
                               remnant_gain=gain, seconds=time.perf_counter() - t0)


def design_conditions(config, names: list[str] | None = None,
                      progress: Callable[[int, int], None] | None = None) -> Design:
    """Predicted accuracy of every condition of a sweep config (``names``: a subset, built in or defined)."""
    from pilotsim.plant import parse_controlled_element
    from pilotsim.simulate import build_model

    wanted = names or config.names()
    resolved = {}
    for n in wanted:
        canon, _ = config.condition(n)
        resolved[canon] = config.condition_run(canon)
    out: dict[str, ConditionPrediction] = {}
    model_name = None
    for i, (name, run) in enumerate(resolved.items()):
        model = build_model(run, parse_controlled_element(run.controlled_element))
        model_name = model.name
        try:
            pred = predict_run(run, model)
        except PilotsimError as exc:
            raise PilotsimError(f"condition {name}: {exc}") from None
        out[name] = pred.model_copy(update={"definition": config.condition(name)[1].model_dump()})
        if progress:
            progress(i + 1, len(resolved))
    return Design(model=model_name or config.run.model, conditions=out)


def load_design_config(data: dict[str, Any], model: str | None = None,
                       params: dict[str, float] | None = None) -> tuple[Any, dict[str, Any]]:
    """(SweepConfig, the [design] table) from a TOML dict; ``model``/``params`` override the run's."""
    from pydantic import ValidationError

    from pilotsim.errors import describe_validation_error
    from pilotsim.sweep import SweepConfig

    data = dict(data)
    design = data.pop("design", {}) or {}
    if not isinstance(design, dict):
        raise PilotsimError("[design] must be a table")
    run = dict(data.get("run") or {})
    if model is not None:
        run["model"] = model
    if params:
        run["params"] = {**run.get("params", {}), **params}
    if run:
        data["run"] = run
    try:
        config = SweepConfig(**data)
    except ValidationError as exc:
        raise PilotsimError(describe_validation_error(exc, "config")) from None
    return config, design


def compare_with_store(design: Design, store_path) -> dict[str, dict[str, dict[str, float | None]]]:
    """Per condition and parameter: predicted std, the Monte-Carlo spread in the store, their ratio.

    Only conditions present in both are compared; a condition whose definition in the store differs
    from the prediction's is refused (the numbers would not be of the same experiment).
    """
    from pilotsim.store import Store

    with Store.open(store_path) as store:
        rows = list(store.rows())
        defs = store.definitions()
    if not rows:
        raise PilotsimError(f"{store_path}: the store holds no results yet")
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for cond, pred in design.conditions.items():
        est = [r["estimates"] for r in rows if r["condition"] == cond]
        if not est:
            continue
        stored = defs.get(cond)
        if stored and pred.definition and stored != pred.definition:
            raise PilotsimError(f"condition {cond} in {store_path} is another experiment ({stored} there, "
                                f"{pred.definition} predicted)")
        per = {}
        for k, pp in pred.parameters.items():
            x = np.array([e[k] for e in est], float)
            sd = float(np.std(x, ddof=1)) if x.size > 1 else float("nan")
            per[k] = {"predicted_std": pp.std, "mc_std": sd, "ratio": pp.std / sd if sd > 0 else None,
                      "predicted_bias": pp.bias, "mc_bias": float(np.mean(x) - pp.true), "n": int(x.size)}
        out[cond] = per
    if not out:
        have = sorted({r["condition"] for r in rows})
        raise PilotsimError(f"{store_path} holds none of the predicted conditions (it has {', '.join(have)})")
    return out


def design_json(design: Design, comparison: dict | None = None) -> dict[str, Any]:
    """The ``--json`` object: {"model", "conditions": {NAME: {identifiable, condition_number, reason,
    parameters: {P: {true, std, std_pct, ...}}, ...}}}; non-finite numbers become null."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    d = design.model_dump()
    if comparison:
        for c, per in comparison.items():
            d["conditions"][c]["monte_carlo"] = per
    return clean(d)


def design_text(design: Design, comparison: dict | None = None) -> str:
    """A plain-text table: predicted std (% of the true value) per condition and parameter."""
    conds = list(design.conditions)
    params = list(next(iter(design.conditions.values())).parameters)
    lines = [f"predicted standard deviation, % of the true value (model {design.model}; output error, closed loop)"]
    head = f"{'parameter':10s} {'true':>7s} " + " ".join(f"{c:>9s}" for c in conds)
    lines.append(head)
    for k in params:
        row = f"{k:10s} {design.conditions[conds[0]].parameters[k].true:7.4g} "
        cells = []
        for c in conds:
            pc = design.conditions[c]
            v = pc.parameters[k].std_pct
            cell = f"{v:.1f}" if math.isfinite(v) else "-"
            if not pc.identifiable:
                cell += "?"
            cells.append(f"{cell:>9s}")
        lines.append(row + " ".join(cells))
    lines.append(f"{'mean':10s} {'':7s} " + " ".join(f"{design.conditions[c].mean_rel_std_pct:9.1f}" for c in conds))
    lines.append(f"{'cond. no.':10s} {'':7s} " + " ".join(f"{design.conditions[c].condition_number:9.3g}"
                                                         for c in conds))
    ranked = sorted((c for c in conds if design.conditions[c].identifiable),
                    key=lambda c: design.conditions[c].mean_rel_std_pct)
    lines.append("ranking (mean relative std, best first): " + (", ".join(ranked) or "none identifiable"))
    for c in conds:
        pc = design.conditions[c]
        if not pc.identifiable:
            lines.append(f"{c}: NOT reliably identifiable ({pc.reason}; condition number "
                         f"{pc.condition_number:.3g}); its numbers (marked ?) are not to be trusted")
    if comparison:
        lines.append("")
        lines.append("prediction against the Monte-Carlo spread (ratio = predicted / observed std)")
        lines.append(f"{'condition':10s} {'parameter':10s} {'predicted':>10s} {'observed':>10s} {'ratio':>6s} {'n':>4s}")
        for c, per in comparison.items():
            for k, v in per.items():
                ratio = "-" if v["ratio"] is None else f"{v['ratio']:.2f}"
                lines.append(f"{c:10s} {k:10s} {v['predicted_std']:10.4g} {v['mc_std']:10.4g} {ratio:>6s} {v['n']:4d}")
    return "\n".join(lines)


def run_design(data: dict[str, Any], names: list[str] | None = None, model: str | None = None,
               params: dict[str, float] | None = None, compare: str | None = None) -> dict[str, Any]:
    """``pilotsim design``: {"design": Design, "json": the --json object, "text": the table}."""
    config, _ = load_design_config(data, model, params)
    design = design_conditions(config, names)
    comparison = compare_with_store(design, compare) if compare else None
    return {"design": design, "json": design_json(design, comparison), "text": design_text(design, comparison)}
