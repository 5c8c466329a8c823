"""Bode figures of frequency-response estimates with model curves, and the self-contained HTML page of
``pilotsim frf`` (also written by ``pilotsim identify -o DIR``)."""

from __future__ import annotations

import base64
import html
import json
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from pilotsim.errors import PilotsimError
from pilotsim.frf import FrfResult, estimate, model_channels, model_grid, open_loop, resolve_model, to_json
from pilotsim.plant import parse_controlled_element

COLORS = ("#c0392b", "#2c3e50", "#27ae60", "#8e44ad")
MARKERS = {"ft": ("o", "target lines"), "fd": ("s", "disturbance lines")}


def _aligned_phase(h: np.ndarray, ref_deg: float | None = None) -> np.ndarray:
    ph = np.degrees(np.unwrap(np.angle(h)))
    if ref_deg is not None and ph.size:
        ph = ph - 360 * np.round((ph[0] - ref_deg) / 360)
    return ph


def bode(channels: dict[str, dict], curves: Sequence[tuple[str, np.ndarray, dict[str, np.ndarray]]] = (),
         title: str = "") -> bytes:
    """Magnitude and phase per channel: estimates with +-2 sigma bars (filled: SNR > 10 dB), curves
    ``(label, omega, {channel: H})`` through them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pilotsim.report.figures import png

    names = list(channels) or [n for _, _, hs in curves[:1] for n in hs]
    fig, axes = plt.subplots(2, len(names), figsize=(4.6 * len(names), 5.2), squeeze=False, sharex="col")
    for j, name in enumerate(names):
        am, ap = axes[0, j], axes[1, j]
        c = channels.get(name)
        ref = None
        if c:
            om = np.array(c["omega"])
            h = np.array(c["re"]) + 1j * np.array(c["im"])
            sd = np.array(c["std"])
            snr = np.array(c["snr_db"])
            mag = np.abs(h)
            ph = _aligned_phase(h)
            if curves and name in curves[0][2] and np.any(curves[0][2][name]):
                # the estimates' phase, unwrapped along frequency, is known only up to a multiple of
                # 360 deg: the one that puts them nearest the first curve (median difference)
                w0, hm0 = curves[0][1], curves[0][2][name]
                phm0 = np.interp(np.log(om), np.log(w0), _aligned_phase(hm0))
                ph = ph - 360 * np.round(np.median(ph - phm0) / 360)
            ref = ph[0] if ph.size else None
            forcing = np.array(c["forcing"])
            for f, (marker, label) in MARKERS.items():
                sel = forcing == f
                if not np.any(sel):
                    continue
                lo = np.minimum(2 * sd[sel], 0.95 * mag[sel])
                dph = np.degrees(np.minimum(2 * sd[sel] / np.maximum(mag[sel], 1e-300), np.pi))
                for good, fill in ((snr[sel] > 10, "black"), (snr[sel] <= 10, "white")):
                    if np.any(good):
                        am.errorbar(om[sel][good], mag[sel][good], yerr=[lo[good], 2 * sd[sel][good]], fmt=marker,
                                    mfc=fill, mec="black", ecolor="#888", ms=5, lw=0.8, capsize=2,
                                    label=f"{label}{'' if fill == 'black' else ' (SNR <= 10 dB)'}")
                        ap.errorbar(om[sel][good], ph[sel][good], yerr=dph[good], fmt=marker, mfc=fill, mec="black",
                                    ecolor="#888", ms=5, lw=0.8, capsize=2)
        for k, (label, omega, hs) in enumerate(curves):
            if name not in hs:
                continue
            hm = hs[name]
            if np.all(hm == 0):
                continue
            phm = _aligned_phase(hm)
            if ref is not None:
                i0 = int(np.argmin(np.abs(omega - np.array(c["omega"])[0])))
                phm = phm - 360 * np.round((phm[i0] - ref) / 360)
            am.loglog(omega, np.abs(hm), color=COLORS[k % len(COLORS)], lw=1.3, label=label)
            ap.semilogx(omega, phm, color=COLORS[k % len(COLORS)], lw=1.3)
        am.set_title(f"${name.replace('H_', 'H_{')}}}$ (input {c['input'] if c else '?'})", fontsize=9)
        _style_bode(am, ap, "|H|")
        am.legend(fontsize=6, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return png(fig)


def open_loop_figure(result: FrfResult, curve: tuple[np.ndarray, np.ndarray] | None) -> bytes:
    """|L| and phase of the open loop, estimates and model, crossover and margins marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pilotsim.report.figures import png

    ce = parse_controlled_element(result.controlled_element)
    fig, (am, ap) = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    hs = {n: np.array(c.re) + 1j * np.array(c.im) for n, c in result.channels.items()}
    om = np.array(next(iter(result.channels.values())).omega)
    L = open_loop(hs, om, ce, result.stick_gain)
    ph = _aligned_phase(L)
    am.loglog(om, np.abs(L), "o", mfc="black", mec="black", ms=4, label="estimates")
    ap.semilogx(om, ph, "o", mfc="black", mec="black", ms=4)
    if curve is not None:
        w, Lm = curve
        phm = _aligned_phase(Lm)
        i0 = int(np.argmin(np.abs(w - om[0])))
        phm = phm - 360 * np.round((phm[i0] - ph[0]) / 360)
        am.loglog(w, np.abs(Lm), color=COLORS[0], lw=1.3, label="fitted model")
        ap.semilogx(w, phm, color=COLORS[0], lw=1.3)
    am.axhline(1, color="#555", lw=0.7, ls=":")
    ap.axhline(-180, color="#555", lw=0.7, ls=":")
    text = []
    for key, m in result.margins.items():
        if m is None:
            continue
        if m.crossover_frequency:
            am.axvline(m.crossover_frequency, color="black" if key == "estimate" else COLORS[0], lw=0.7, ls="--")
        text.append(f"{key}: $\\omega_c$ {_f(m.crossover_frequency)} rad/s, PM {_f(m.phase_margin)} deg, "
                    f"GM {_f(m.gain_margin)}")
    am.set_title("open loop $L = K_{du} H_c (H_e - H_x)$\n" + "\n".join(text), fontsize=8)
    am.legend(fontsize=7)
    _style_bode(am, ap, "|L|")
    fig.tight_layout()
    return png(fig)


def _f(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def model_curves(result: FrfResult) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """The fitted model's channel responses on a dense grid, if the result has a fit."""
    if result.fit is None:
        return None
    ce = parse_controlled_element(result.controlled_element)
    model = resolve_model(result.fit.model, ce, result.stick_gain)
    grid = model_grid(result)
    theta = model.vector(result.fit.estimates, check_bounds=False)
    return grid, model_channels(model, theta, grid)


def figures_for(result: FrfResult, stem: str) -> dict[str, tuple[str, bytes]]:
    figs: dict[str, tuple[str, bytes]] = {}
    if not result.channels:
        return figs
    mc = model_curves(result)
    curves = [(f"{result.fit.model} (fit)", *mc)] if mc else []
    chans = {n: c.model_dump() for n, c in result.channels.items()}
    figs[f"{stem}_bode"] = (f"{result.file}: estimates (+-2 sigma) and the fitted model", bode(chans, curves))
    ce = parse_controlled_element(result.controlled_element)
    from pilotsim.frf import loop_pilot

    curve = (mc[0], result.stick_gain * ce.response(mc[0]) * loop_pilot(mc[1])) if mc else None
    figs[f"{stem}_open_loop"] = (f"{result.file}: open loop, crossover and margins", open_loop_figure(result, curve))
    return figs


def _table(result: FrfResult) -> str:
    if not result.channels:
        return f"<p><b>No estimate:</b> {html.escape(result.statement or '')}</p>"
    rows = []
    names = list(result.channels)
    first = result.channels[names[0]]
    head = "".join(f"<th>|{n}|</th><th>phase {n}, deg</th><th>std {n}</th><th>SNR {n}, dB</th>" for n in names)
    for i, w in enumerate(first.omega):
        cells = []
        for n in names:
            c = result.channels[n]
            h = complex(c.re[i], c.im[i])
            cells.append(f"<td>{abs(h):.4g}</td><td>{np.degrees(np.angle(h)):.1f}</td><td>{c.std[i]:.2g}</td>"
                         f"<td>{c.snr_db[i]:.1f}</td>")
        rows.append(f"<tr><td>{w:.3f}</td><td>{first.forcing[i]}</td>{''.join(cells)}</tr>")
    return (f"<table><tr><th>&omega;, rad/s</th><th>forcing</th>{head}</tr>{''.join(rows)}</table>")


def _margin_table(result: FrfResult) -> str:
    rows = []
    for key, m in result.margins.items():
        if m is None:
            rows.append(f"<tr><td>{key}</td><td colspan=4>-</td></tr>")
            continue
        rows.append(f"<tr><td>{key}</td><td>{_f(m.crossover_frequency, '.4g')}</td><td>{_f(m.phase_margin, '.2f')}</td>"
                    f"<td>{_f(m.gain_margin, '.3g')}</td><td>{_f(m.phase_crossover_frequency, '.4g')}</td></tr>")
    return ("<table><tr><th></th><th>crossover, rad/s</th><th>phase margin, deg</th><th>gain margin</th>"
            f"<th>phase crossover, rad/s</th></tr>{''.join(rows)}</table>")


def _fit_table(result: FrfResult) -> str:
    fit = result.fit
    if fit is None:
        return ""
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.4g}</td><td>{fit.std_errors.get(k, float('nan')):.2g}</td></tr>"
                   for k, v in fit.estimates.items())
    return (f"<p>Fit: <code>{html.escape(fit.model)}</code> ({fit.estimator}), VAF {fit.vaf:.2f} %, "
            f"{'converged' if fit.converged else 'NOT converged'}.</p>"
            f"<table><tr><th>parameter</th><th>estimate</th><th>std error</th></tr>{rows}</table>")


def page(results: Sequence[FrfResult], figs: dict[str, tuple[str, bytes]], title: str = "pilotsim frf") -> str:
    sections = []
    for i, r in enumerate(results):
        imgs = "".join(f'<figure><img alt="{html.escape(t)}" src="data:image/png;base64,{base64.b64encode(b).decode()}">'
                       f"<figcaption>{html.escape(t)}</figcaption></figure>"
                       for name, (t, b) in figs.items() if name.startswith(f"r{i}_"))
        sections.append(
            f"<h2>{html.escape(r.file)}{f' (struct {html.escape(r.group)})' if r.group else ''}</h2><p>Layout of <code>{html.escape(r.model)}</code>; {r.segments} segment(s) "
            f"({r.periods} period(s) per record) of a {r.window:g} s window; controlled element "
            f"<code>{html.escape(r.controlled_element)}</code>"
            f"{' (<b>the default: the file does not name one</b>; margins assume it)' if r.controlled_element_source == 'default' else ''}"
            f", stick gain {r.stick_gain:g}. std: "
            f"{'spread of the segments' if r.segments > 1 else 'from the remnant at the neighbouring bins'}.</p>"
            f"{_fit_table(r)}<h3>Open-loop margins</h3>{_margin_table(r)}{imgs}<h3>Estimates</h3>{_table(r)}")
    data = "\n".join(json.dumps(to_json(r)) for r in results)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; padding: 0 1em; }}
h1 {{ font-size: 1.5em; }} h2 {{ font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }}
table {{ border-collapse: collapse; font-size: 0.8em; margin: 0.5em 0 1em; }}
td, th {{ border: 1px solid #ddd; padding: 2px 8px; text-align: right; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; }} figcaption {{ font-size: 0.9em; color: #555; }}
pre {{ background: #f6f6f6; padding: 1em; font-size: 0.7em; overflow-x: auto; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>Fourier-coefficient estimates of the pilot's frequency responses at the forcing frequencies (markers:
circles at the target's lines, squares at the disturbance's; filled where SNR &gt; 10 dB; bars +-2 sigma),
the fitted model through them, and the open loop L = K_du H_c (H_e - H_x) with its crossover frequency,
phase margin and gain margin (python-control). Method: docs/frequency.md.</p>
{''.join(sections)}
<h2>JSON</h2><pre>{html.escape(data)}</pre>
</body></html>
"""


def write_frf_report(results: Sequence[FrfResult], out_dir: str | Path, title: str = "pilotsim frf",
                     extra_files: dict[str, str] | None = None) -> Path:
    """index.html (figures embedded), figures/*.png and frf.jsonl in out_dir, each file moved in whole."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PilotsimError(f"{out}: exists and is not a folder")
    if not out.parent.exists():
        raise PilotsimError(f"{out}: folder {out.parent} does not exist")
    figs: dict[str, tuple[str, bytes]] = {}
    for i, r in enumerate(results):
        figs.update(figures_for(r, f"r{i}"))
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmp:
        tmpd = Path(tmp)
        (tmpd / "figures").mkdir()
        for name, (_, data) in figs.items():
            (tmpd / "figures" / f"{name}.png").write_bytes(data)
        (tmpd / "frf.jsonl").write_text("".join(json.dumps(to_json(r)) + "\n" for r in results))
        for name, text in (extra_files or {}).items():
            (tmpd / name).write_text(text)
        (tmpd / "index.html").write_text(page(results, figs, title))
        out.mkdir(exist_ok=True)
        (out / "figures").mkdir(exist_ok=True)
        for f in sorted(tmpd.rglob("*")):
            if f.is_file():
                shutil.move(str(f), str(out / f.relative_to(tmpd)))
    return out / "index.html"


def bode_before_after(record, before: tuple, after: tuple, window: float | None = None) -> bytes | None:
    """Bode view for ``pilotsim diagnose``: the estimates (layout of the final model) with the base
    model and the extended model drawn through them; ``before``/``after`` = (PilotModel, theta).
    None where the record has no forcing lines to estimate at."""
    (m0, th0), (m1, th1) = before, after
    try:
        est = estimate([record], m1, window)
    except PilotsimError:
        return None
    grid = model_grid(est)
    curves = [(f"before: {m0.name}", grid, model_channels(m0, th0, grid, m1.inputs)),
              (f"after: {m1.name}", grid, model_channels(m1, th1, grid))]
    if not est["channels"]:
        return None
    return bode(est["channels"], curves, "Frequency-response estimates with the model before and after")


def write_identify_report(rows: Sequence[dict], out_dir: str | Path, group: str | None = None,
                          window: float | None = None) -> Path:
    """``pilotsim identify -o DIR``: the frf page for each fitted file, with fits.jsonl beside it.
    A file whose forcing gives no estimates gets a statement on the page instead of figures."""
    from pilotsim.frf import frf_records
    from pilotsim.io import read_record
    from pilotsim.records import FitResult

    results = []
    for row in rows:
        fit = FitResult(**{k: v for k, v in row.items() if k in FitResult.model_fields})
        record = read_record(row["file"], group=group)
        try:
            res = frf_records([record], [row["file"]], fit.model, fit, window)
            results.append(res.model_copy(update={"group": group}) if group else res)
        except PilotsimError as exc:
            results.append(FrfResult(file=row["file"], files=[row["file"]], model=fit.model, channels={},
                                     statement=str(exc), fit=fit, margins={"estimate": None, "model": None},
                                     segments=0, periods=0, window=fit.window,
                                     controlled_element=str(record.metadata.get("controlled_element", "")),
                                     stick_gain=float(record.metadata.get("stick_gain", 0.0)), open_loop=""))
    text = "".join(json.dumps(r) + "\n" for r in rows)
    return write_frf_report(results, out_dir, "pilotsim identify", {"fits.jsonl": text})


def _style_bode(am, ap, magnitude_label: str) -> None:
    """Labels, ticks and grid of a magnitude/phase pair of axes."""
    am.set_ylabel(magnitude_label, fontsize=8)
    ap.set_ylabel("phase, deg", fontsize=8)
    ap.set_xlabel("$\\omega$, rad/s", fontsize=8)
    for ax in (am, ap):
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", lw=0.3, color="#ddd")
