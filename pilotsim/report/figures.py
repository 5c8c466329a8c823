"""The paper's figures, drawn from a results store and its sweep configuration (matplotlib, Agg)."""

from __future__ import annotations

import io
import math
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pilotsim.forcing import create  # noqa: E402
from pilotsim.forcing.builtin import Multisine  # noqa: E402
from pilotsim.plant import parse_controlled_element  # noqa: E402
from pilotsim.simulate import forcing_context, simulate  # noqa: E402
from pilotsim.spectra import analytic_magnitude, band_edges, band_power, window_spectrum  # noqa: E402

UNITS = {"K_pv": "-", "T_L": "s", "T_I": "s", "K_pm": "-", "tau_v": "s", "tau_m": "s", "omega_nm": "rad/s",
         "zeta_nm": "-"}


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def histograms(param: str, values: dict[str, np.ndarray], summary: dict[str, Any], true: float) -> bytes:
    """Figs. 11-13: one histogram per condition with the true value, mean, sigma, D and p."""
    conds = list(values)
    fig, axes = plt.subplots(1, len(conds), figsize=(2.3 * len(conds), 2.6), sharey=False, squeeze=False)
    for ax, c in zip(axes[0], conds):
        s = summary[c][param]
        lo, hi = min(values[c].min(), true), max(values[c].max(), true)  # each condition on its own axis
        pad = 0.05 * (hi - lo or abs(true) or 1)
        ax.hist(values[c], bins=15, range=(lo - pad, hi + pad), color="#7aa6c2", edgecolor="white")
        ax.axvline(true, color="black", ls="--", lw=1, label="true")
        ax.axvline(s["mean"], color="#c0392b", lw=1.2, label="mean")
        d = "-" if s["lilliefors_D"] is None else f"{s['lilliefors_D']:.3f}"
        p = "-" if s["lilliefors_p"] is None else f"{s['lilliefors_p']:.3f}"
        sigma = "-" if s["std"] is None else f"{s['std']:.3g}"
        ax.set_title(f"{c}\n$\\sigma$={sigma}  D={d}  p={p}", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("count", fontsize=8)
    axes[0][0].legend(fontsize=6, loc="upper left")
    fig.suptitle(f"{param} ({UNITS.get(param, '-')}) estimates per condition", fontsize=10, y=1.0)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return png(fig)


def bias_and_spread(summary: dict[str, Any], params: list[str]) -> bytes:
    """Fig. 14: bias +- standard deviation (% of true) per parameter across conditions;
    markers filled where the Lilliefors test finds the estimates normal (p >= 0.05)."""
    conds = list(summary)
    ncol = 4
    nrow = math.ceil(len(params) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    x = np.arange(len(conds))
    for i, param in enumerate(params):
        ax = axes[i // ncol][i % ncol]
        bias = np.array([np.nan if summary[c][param]["bias_pct"] is None else summary[c][param]["bias_pct"]
                         for c in conds])
        std = np.array([np.nan if summary[c][param]["std_pct"] is None else summary[c][param]["std_pct"]
                        for c in conds])
        ax.axhline(0, color="grey", lw=0.8)
        ax.errorbar(x, bias, yerr=std, fmt="none", ecolor="#34495e", capsize=3, lw=1)
        for xi, b, c in zip(x, bias, conds):
            normal = summary[c][param]["normal"]
            ax.plot(xi, b, "o", ms=6, color="#2c3e50", mfc="#2c3e50" if normal else "white")
        ax.set_xticks(x, conds, fontsize=7, rotation=45)
        ax.set_title(param, fontsize=9)
        ax.set_ylabel("bias, % of true", fontsize=7)
        ax.tick_params(labelsize=7)
    for j in range(len(params), nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    fig.suptitle("Bias (marker) and standard deviation (bar), % of the true value; filled: normal (p >= 0.05)",
                 fontsize=10)
    fig.tight_layout()
    return png(fig)


def _signals(config, specs: dict) -> tuple[dict, Any, np.ndarray]:
    run = config.run
    ce = parse_controlled_element(run.controlled_element)
    ctx = forcing_context(run, ce)
    n = int(round(run.duration * run.fs))
    t = np.arange(n) / run.fs
    ffs = {c: create(s.name, s.params) for c, s in specs.items()}
    return ffs, ctx, t


def forcing_magnitudes(config, specs: dict) -> bytes:
    """Figs. 5-6: |F(j omega)| of the target signals with unity-gain single and double integrators."""
    ffs, ctx, t = _signals(config, specs)
    shown = {c: f for c, f in ffs.items() if c != "NO"}
    fig, axes = plt.subplots(1, len(shown), figsize=(3.0 * len(shown), 2.8), squeeze=False, sharey=True)
    nw = int(round(ctx.measurement_window * ctx.fs))
    w = np.logspace(-1, math.log10(50), 600)
    for ax, (c, ff) in zip(axes[0], shown.items()):
        mag = analytic_magnitude(ff, w, ctx)
        if mag is None:
            om, m = window_spectrum(ff.signal(t, ctx), ctx.fs, nw)
            keep = (om > 0) & (om <= 50) & (m > 1e-6 * m.max())
            ax.vlines(om[keep], 1e-6, m[keep], color="#2c3e50", lw=1.2)
            ax.plot(om[keep], m[keep], "o", ms=3, color="#2c3e50")
        else:
            ax.loglog(w, mag, color="#2c3e50", lw=1)
        ax.loglog(w, 1 / w, "--", color="#e67e22", lw=1, label="1/|j$\\omega$|")
        ax.loglog(w, 1 / w**2, ":", color="#27ae60", lw=1.2, label="1/|j$\\omega$|$^2$")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(1e-6, 1e3)
        ax.set_title(c, fontsize=9)
        ax.set_xlabel("$\\omega$, rad/s", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("|F(j$\\omega$)|, rad s", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Fourier magnitudes of the target signals", fontsize=10)
    fig.tight_layout()
    return png(fig)


def band_powers(config, specs: dict) -> tuple[bytes, dict[str, list[float]], list[float]]:
    """Figs. 7-8: power averaged over the 10 bands around the multisine target frequencies (0-20 rad/s)."""
    ffs, ctx, t = _signals(config, specs)
    centres, _, _ = Multisine(table="target").components(ctx)
    edges = band_edges(centres)
    nw = int(round(ctx.measurement_window * ctx.fs))
    powers: dict[str, list[float]] = {}
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for c, ff in ffs.items():
        if c == "NO":
            continue
        om, m = window_spectrum(ff.signal(t, ctx), ctx.fs, nw)
        p = band_power(om, m, edges)
        powers[c] = [float(v) for v in p]
        ax.semilogy(centres, p, "o-", ms=4, lw=1, label=c)
    ax.set_xscale("log")
    ax.set_xlabel("band centre (multisine target frequency), rad/s", fontsize=8)
    ax.set_ylabel("mean |F(j$\\omega$)| in band, rad s", fontsize=8)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title("Averaged power in 10 bands around the multisine target frequencies", fontsize=9)
    ax.tick_params(labelsize=7)
    return png(fig), powers, [float(c) for c in centres]


def time_traces(run, condition: str, seed: int, seconds: float = 60.0) -> bytes:
    """Figs. 9-10: f_t and x; u and n; e, for the first 60 s of one simulated run (degrees) of the
    condition's RunConfig ``run``."""
    run = run.model_copy(update={"seed": seed})
    rec = simulate(run)
    k = rec.t <= seconds
    deg = np.rad2deg
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 5.5), sharex=True)
    axes[0].plot(rec.t[k], deg(rec.ft[k]), color="#7f8c8d", lw=1.2, label="$f_t$")
    axes[0].plot(rec.t[k], deg(rec.x[k]), color="#2c3e50", lw=0.9, label="x")
    axes[1].plot(rec.t[k], deg(rec.u[k]), color="#2c3e50", lw=0.8, label="u")
    axes[1].plot(rec.t[k], deg(rec.extra["n"][k]), color="#e67e22", lw=0.8, label="n")
    axes[2].plot(rec.t[k], deg(rec.e[k]), color="#2c3e50", lw=0.8, label="e")
    for ax, lab in zip(axes, ("a) target and state, deg", "b) control and remnant, deg", "c) error, deg")):
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel(lab, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[2].set_xlabel("t, s", fontsize=8)
    fig.suptitle(f"Example time traces, condition {condition}", fontsize=10)
    fig.tight_layout()
    return png(fig)
