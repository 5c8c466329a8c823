"""The HTML report of a diagnosis: measured u against the model before and after, residual spectra
with the forcing frequencies marked, and the evidence for each candidate effect."""

from __future__ import annotations

import base64
import html
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from pilotsim.errors import PilotsimError


def _figures(diagnosis) -> dict[str, tuple[str, bytes]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pilotsim.diagnose.discrepancy import sinusoid_bins
    from pilotsim.report.figures import png

    first, last = diagnosis.fits[0], diagnosis.fits[-1]
    p = first.problem
    t = p.record.t[p.start:p.n]
    figs = {}
    span = t <= t[0] + 20
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    for ax, f, label in ((axes[0], first, "before"), (axes[1], last, "after")):
        ax.plot(t[span], p.u[span], color="#7f8c8d", lw=1.2, label="measured u")
        ax.plot(t[span], f.problem.predict(f.theta)[span], color="#c0392b", lw=0.9, label=f"{f.model.name}")
        ax.set_ylabel(f"u ({label})", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
        ax.tick_params(labelsize=7)
    axes[1].set_xlabel("t, s", fontsize=8)
    fig.suptitle("Measured control output against the model, first 20 s of the window", fontsize=10)
    fig.tight_layout()
    figs["traces"] = ("Measured u and model output before and after", png(fig))

    fs = p.fs
    omega = 2 * np.pi * np.fft.rfftfreq(p.nw, 1 / fs)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for f, label, color in ((first, "before", "#c0392b"), (last, "after", "#2c3e50")):
        r = f.problem.u - f.problem.predict(f.theta)
        ax.loglog(omega[1:], np.abs(np.fft.rfft(r))[1:] / fs, color=color, lw=0.7, alpha=0.8, label=label)
    rec, s = p.record, slice(p.start, p.n)
    for name, color in (("ft", "#27ae60"), ("fd", "#e67e22")):
        if rec.has(name):
            for b in sinusoid_bins(rec.signal(name)[s]):
                ax.axvline(omega[b], color=color, lw=0.6, ls="--")
    ax.set_xlim(omega[1], min(omega[-1], 100))
    ax.set_xlabel("$\\omega$, rad/s (dashed: target green, disturbance orange)", fontsize=8)
    ax.set_ylabel("|residual(j$\\omega$)|", fontsize=8)
    ax.legend(fontsize=7)
    ax.tick_params(labelsize=7)
    ax.set_title("Residual spectra before and after, forcing frequencies marked", fontsize=9)
    figs["spectra"] = ("Residual spectra before and after", png(fig))
    from pilotsim.frf_report import bode_before_after

    bode_png = bode_before_after(p.record, (first.model, first.theta), (last.model, last.theta), p.window)
    if bode_png is not None:
        figs["bode"] = ("Frequency-response estimates (+-2 sigma) with the model before and after", bode_png)

    steps = [st for st in diagnosis.to_json()["steps"] if st["candidates"]]
    if steps:
        fig, axes = plt.subplots(2, len(steps), figsize=(4.2 * len(steps), 5.4), squeeze=False)
        for j, st in enumerate(steps):
            cands = st["candidates"]
            names = [c["effect"] for c in cands]
            named = (diagnosis.named_effects + [None])[j]
            colors = ["#c0392b" if c["effect"] == named else "#7aa6c2" for c in cands]
            ax = axes[0, j]
            ax.barh(names, [-math.log10(max(c["p_adjusted"], 1e-16)) for c in cands], color="#7aa6c2")
            ax.axvline(-math.log10(diagnosis.alpha), color="black", ls=":", lw=1,
                       label=f"alpha = {diagnosis.alpha:g}")
            ax.set_xlabel("-log10 p (corrected for all candidates)", fontsize=7)
            ax.set_title(f"is something missing from {st['model']}?", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=6)
            ax = axes[1, j]
            if all(c.get("bic_gain") is not None for c in cands):
                ax.barh(names, [max(c["bic_gain"], 0.0) for c in cands], color=colors)
                ax.set_xlabel("BIC gain of the refit (red: named)", fontsize=7)
                ax.set_title("which effect explains it best?", fontsize=8)
            else:
                ax.text(0.5, 0.5, "nothing significant:\nno refits", ha="center", va="center", fontsize=8,
                        transform=ax.transAxes)
                ax.set_axis_off()
            ax.tick_params(labelsize=7)
        fig.suptitle("Evidence per candidate: the calibrated test, then the refits", fontsize=9)
        fig.tight_layout()
        figs["evidence"] = ("Evidence for each candidate effect", png(fig))
    return figs


def write_diagnosis_report(diagnosis, out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PilotsimError(f"{out}: exists and is not a folder")
    if not out.parent.exists():
        raise PilotsimError(f"{out}: folder {out.parent} does not exist")
    figs = _figures(diagnosis)
    data = diagnosis.to_json()
    rows = []
    for st in data["steps"]:
        d = st["discrepancy"]
        ft = d["frequency"]["target"]
        fd = d["frequency"]["disturbance"]
        corr = ", ".join(f"{k}: {v['max_abs']:.3f}{' (!)' if v['exceeds'] else ''}" for k, v in d["correlation"].items())
        rows.append(f"<tr><td>{html.escape(st['model'])}</td><td>{st.get('added_effect') or '-'}</td>"
                    f"<td>{st['vaf']:.2f}</td><td>{st['cost']:.4g}</td><td>{st['bic']:.1f}</td>"
                    f"<td>{_num(ft['ratio'])} (p {_num(ft['p_value'])})</td><td>{_num(fd['ratio'])} (p {_num(fd['p_value'])})</td>"
                    f"<td>{html.escape(corr)}</td><td>{_num(d['time']['change'])}</td>"
                    f"<td>{_num(d['amplitude']['share_at_peak'])}</td></tr>")
    cand_rows = []
    for st in data["steps"]:
        for c in st["candidates"]:
            refit = (f"<td>{c['lr']:.1f}</td><td>{_num(c.get('lr_p'))}</td><td>{c['bic_gain']:.1f}</td><td>{c['vaf']:.2f}</td>"
                     f"<td>{html.escape(', '.join(f'{k} {v:.3g}' for k, v in c['parameters'].items()))}</td>"
                     if c.get("lr") is not None else "<td colspan=5>not refitted</td>")
            cand_rows.append(f"<tr><td>{html.escape(st['model'])}</td><td>{c['effect']}</td><td>{c['statistic']:.2f}</td>"
                             f"<td>{c['probes']}</td><td>{c['p_value']:.3g}</td><td>{c['p_adjusted']:.3g}</td>"
                             f"{refit}</tr>")
    imgs = "".join(f'<figure><img alt="{html.escape(t)}" src="data:image/png;base64,{base64.b64encode(b).decode()}">'
                   f"<figcaption>{html.escape(t)}</figcaption></figure>" for t, b in figs.values())
    named = ", ".join(diagnosis.named_effects) or "nothing: no candidate effect is significant"
    page = f"""<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>pilotsim diagnosis</title>
<style>body {{ font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; padding: 0 1em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.8em; margin-bottom: 1.5em; }} td, th {{ border: 1px solid #ddd; padding: 2px 6px; }}
img {{ max-width: 100%; }} figcaption {{ color: #555; font-size: 0.9em; }} h2 {{ border-bottom: 1px solid #ccc; }}</style></head><body>
<h1>pilotsim diagnosis</h1>
<p><code>{html.escape(diagnosis.file)}</code>: base model <code>{html.escape(diagnosis.base_model)}</code>,
final model <code>{html.escape(diagnosis.final_model)}</code>. Named: <b>{html.escape(named)}</b>.</p>
<h2>The gap, step by step</h2>
<table><tr><th>model</th><th>added</th><th>VAF %</th><th>cost</th><th>BIC</th><th>target-line power / floor</th>
<th>disturbance-line power / floor</th><th>max |corr| of residual ((!): beyond the 99 % bound)</th>
<th>gain change over window</th><th>share of u at its peak</th></tr>{''.join(rows)}</table>
<h2>Candidates</h2>
<p>Statistic: the largest squared score z along the effect's probes, z standardised by the remnant's
estimated spectrum (so coloured remnant is allowed for); p from the joint Gaussian null of all
probes, corrected for all candidates by the min-p method. When the smallest corrected p is below
alpha ({diagnosis.alpha:g}), the model misses something: every candidate is refitted within its
bounds, and the largest positive BIC gain is named.</p>
<table><tr><th>model</th><th>effect</th><th>statistic</th><th>probes</th><th>p</th><th>p corrected</th><th>LR of refit</th><th>bootstrap p of LR</th>
<th>BIC gain</th><th>VAF % with it</th><th>fitted effect parameters</th></tr>{''.join(cand_rows)}</table>
{imgs}
<h2>JSON</h2><pre style="font-size:0.75em">{html.escape(json.dumps(data, indent=1))}</pre></body></html>"""
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmp:
        tmpd = Path(tmp)
        (tmpd / "index.html").write_text(page)
        (tmpd / "diagnosis.json").write_text(json.dumps(data, indent=1))
        for name, (_, b) in figs.items():
            (tmpd / f"{name}.png").write_bytes(b)
        out.mkdir(exist_ok=True)
        for f in tmpd.iterdir():
            shutil.move(str(f), str(out / f.name))
    return out / "index.html"


def _num(v) -> str:
    return "-" if v is None else f"{v:.3g}"
