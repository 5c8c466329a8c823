"""Validation of ``pilotsim frf`` (numbers quoted in docs/frequency.md).

1. Remnant-free MS data, pool2011: two-channel interpolation error per line against the true H_pv,
   H_pm, and the naive alternative (pair each line with the nearest line of the other forcing and
   take H equal at both).
2. Default 20 % remnant, 20 realizations: the 20-record average against the remnant-free estimates
   at each line, with its SNR; the std reported for one record against the spread of the 20
   single-record estimates.
3. AE4320 identification and validation runs: H_p at the 20 lines, the three visual models fitted
   to each run and drawn through them, crossover and phase margin of each (figures in docs/figures).
4. CPHS2017: the feedforward estimate times the plant, H_ff H_c (1 for the exact inverse), at the
   lowest target lines of each trial.

Usage: .venv/bin/python benchmarks/validate_frf.py [--quick]
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

import numpy as np

from pilotsim.frf import estimate, find_lines, frf_records, model_channels, segment_spectra
from pilotsim.identify import identify
from pilotsim.io import read_record
from pilotsim.models import get_model
from pilotsim.simulate import simulate_config

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
AE4320_CE = "10.62*(s+0.99)/(s*(s^2+2.58*s+7.61))"


def h(c) -> np.ndarray:
    return np.array(c["re"] if isinstance(c, dict) else c.re) + 1j * np.array(c["im"] if isinstance(c, dict) else c.im)


def naive_pairing(rec, model) -> dict[str, np.ndarray]:
    """Each line paired with the nearest line of the other forcing, H taken equal at both."""
    nw = rec.window_samples()
    ln = find_lines(rec, nw, None, "naive")
    s = segment_spectra(rec, nw, ln, ("u", "e", "x", "ft", "fd"))[0]
    F = np.where(ln.forcing == "ft", s["ft"][ln.bins], s["fd"][ln.bins])
    T = {k: s[k][ln.bins] / F for k in ("u", "e", "x")}
    out = np.zeros((2, ln.bins.size), complex)
    for i in range(ln.bins.size):
        other = np.flatnonzero(ln.forcing != ln.forcing[i])
        j = other[np.argmin(np.abs(ln.omega[other] - ln.omega[i]))]
        A = np.array([[T["e"][i], T["x"][i]], [T["e"][j], T["x"][j]]])
        out[:, i] = np.linalg.solve(A, [T["u"][i], T["u"][j]])
    return {"H_pv": out[0], "H_pm": -out[1]}


def part1() -> None:
    print("## 1. Remnant-free MS data, two channels (pool2011, Table 1 values)\n")
    m = get_model("pool2011")
    rec = simulate_config({"remnant_ratio": 0})
    est = estimate([rec], m)["channels"]
    naive = naive_pairing(rec, m)
    om = np.array(est["H_pv"]["omega"])
    truth = model_channels(m, m.nominal, om)
    print("| omega rad/s | line | H_pv mag % | H_pv phase deg | H_pm mag % | H_pm phase deg | naive H_pv % / deg | naive H_pm % / deg |")
    print("|---|---|---|---|---|---|---|---|")
    err = {}
    for n in ("H_pv", "H_pm"):
        err[n] = (100 * (np.abs(h(est[n])) / np.abs(truth[n]) - 1), np.degrees(np.angle(h(est[n]) / truth[n])))
        err["naive " + n] = (100 * (np.abs(naive[n]) / np.abs(truth[n]) - 1), np.degrees(np.angle(naive[n] / truth[n])))
    for i, w in enumerate(om):
        print(f"| {w:.3f} | {est['H_pv']['forcing'][i]} | {err['H_pv'][0][i]:+.2f} | {err['H_pv'][1][i]:+.2f} | "
              f"{err['H_pm'][0][i]:+.2f} | {err['H_pm'][1][i]:+.2f} | {err['naive H_pv'][0][i]:+.1f} / "
              f"{err['naive H_pv'][1][i]:+.1f} | {err['naive H_pm'][0][i]:+.1f} / {err['naive H_pm'][1][i]:+.1f} |")
    print()
    for n, (a, p) in err.items():
        print(f"- {n}: median |error| {np.median(np.abs(a)):.2f} % and {np.median(np.abs(p)):.2f} deg; "
              f"worst {np.max(np.abs(a)):.2f} % (at {om[np.argmax(np.abs(a))]:.3f} rad/s) and "
              f"{np.max(np.abs(p)):.2f} deg (at {om[np.argmax(np.abs(p))]:.3f} rad/s)")
    print()


def part1b() -> None:
    print("## 1b. Remnant-free pursuit loop, two channels (1/s, H_fb on e, H_ff on ft)\n")
    from pilotsim.plant import parse_controlled_element
    from pilotsim.records import RunConfig
    from pilotsim.simulate import build_model

    cfg = {"model": "visual-lead", "effects": ["target_feedforward"], "remnant_ratio": 0, "controlled_element": "1/s",
           "stick_gain": 1.0, "params": {"K_ff": 0.8, "K_pv": 2.0, "T_L": 0.1}}
    m = build_model(RunConfig(**cfg), parse_controlled_element("1/s"))
    est = estimate([simulate_config(cfg)], m)["channels"]
    for n, c in est.items():
        om = np.array(c["omega"])
        t = model_channels(m, m.vector(cfg["params"]), om)[n]
        a = 100 * (np.abs(h(c)) / np.abs(t) - 1)
        p = np.degrees(np.angle(h(c) / t))
        print(f"- {n}: median |error| {np.median(np.abs(a)):.2f} % and {np.median(np.abs(p)):.2f} deg; worst "
              f"{np.max(np.abs(a)):.2f} % (at {om[np.argmax(np.abs(a))]:.3f} rad/s) and {np.max(np.abs(p)):.2f} deg "
              f"(at {om[np.argmax(np.abs(p))]:.3f} rad/s)")
    print()


def part2(n_real: int) -> None:
    print(f"## 2. Default 20 % remnant, {n_real} realizations (pool2011, MS)\n")
    m = get_model("pool2011")
    clean = estimate([simulate_config({"remnant_ratio": 0})], m)["channels"]
    recs = [simulate_config({"seed": s}) for s in range(n_real)]
    singles = [estimate([r], m)["channels"] for r in recs]
    avg = estimate(recs, m)["channels"]
    for n in ("H_pv", "H_pm"):
        c0 = h(clean[n])
        hs = np.array([h(s[n]) for s in singles])
        emp = np.sqrt(np.sum(np.abs(hs - hs.mean(0)) ** 2, 0) / (len(hs) - 1))
        rep = np.sqrt(np.mean(np.array([s[n]["std"] for s in singles]) ** 2, 0))
        ha = h(avg[n])
        snr = np.array(avg[n]["snr_db"])
        mag = 100 * (np.abs(ha) / np.abs(c0) - 1)
        ph = np.degrees(np.angle(ha / c0))
        print(f"### {n}\n")
        print(f"| omega rad/s | line | SNR of the average, dB | mag error % | phase error deg | within 5 %/3 deg | "
              f"reported std (1 record) / spread of {n_real} | reported std of the average x sqrt({n_real}) / spread |")
        print("|---|---|---|---|---|---|---|---|")
        for i, w in enumerate(clean[n]["omega"]):
            ok = abs(mag[i]) <= 5 and abs(ph[i]) <= 3
            print(f"| {w:.3f} | {clean[n]['forcing'][i]} | {snr[i]:.1f} | {mag[i]:+.1f} | {ph[i]:+.1f} | "
                  f"{'yes' if ok else 'no'} | {rep[i] / emp[i]:.2f} | {avg[n]['std'][i] * np.sqrt(n_real) / emp[i]:.2f} |")
        hi = snr > 10
        within = (np.abs(mag) <= 5) & (np.abs(ph) <= 3)
        ratio = rep / emp
        print(f"\n- lines with SNR > 10 dB: {hi.sum()} of {snr.size}; of those within 5 % and 3 deg of remnant-free: "
              f"{(within & hi).sum()}")
        rel = 10 ** (-snr / 20)
        print(f"- the average's relative standard error 10^(-SNR/20) at those lines: median {np.median(rel[hi]):.3f}")
        print(f"- reported/empirical spread (one record): median {np.median(ratio):.2f}, range {ratio.min():.2f} to "
              f"{ratio.max():.2f}; within a factor 1.5 at {np.sum((ratio < 1.5) & (ratio > 1 / 1.5))} of {ratio.size} "
              "lines\n")


def part3(figdir: Path | None) -> None:
    print("## 3. AE4320 (compensatory, visual-only)\n")
    path = DATA / "ae4320" / "ae4320_dataset.mat"
    if not path.exists():
        print("(../shared/data/ae4320 absent: skipped)\n")
        return
    for g in ("identification", "validation"):
        rec = read_record(path, group=g)
        rows = []
        results = []
        for name in ("visual-gain", "visual-lead", "visual-leadlag"):
            fit = identify(rec, name)
            r = frf_records([rec], [f"{path.name} ({g})"], name, fit, controlled_element=AE4320_CE)
            results.append(r)
            mm = r.margins["model"]
            rows.append(f"| {name} | {fit.vaf:.1f} | {mm.crossover_frequency:.3f} | {mm.phase_margin:.1f} | "
                        f"{mm.gain_margin:.2f} |")
        r0 = results[0]
        me = r0.margins["estimate"]
        c = r0.channels["H_p"]
        print(f"### {g} run\n")
        print("| omega rad/s | line | abs(H_p) | phase deg | std | SNR dB |")
        print("|---|---|---|---|---|---|")
        for i, w in enumerate(c.omega):
            hv = complex(c.re[i], c.im[i])
            print(f"| {w:.3f} | {c.forcing[i]} | {abs(hv):.3f} | {np.degrees(np.angle(hv)):.1f} | {c.std[i]:.3f} | "
                  f"{c.snr_db[i]:.1f} |")
        print("\n| open loop from | VAF % | crossover rad/s | phase margin deg | gain margin |")
        print("|---|---|---|---|---|")
        print(f"| estimates | - | {me.crossover_frequency:.3f} | {me.phase_margin:.1f} | {me.gain_margin:.2f} |")
        print("\n".join(rows) + "\n")
        if figdir is not None:
            from pilotsim.frf_report import bode, model_curves

            curves = []
            for r in results:
                grid, mc = model_curves(r)
                curves.append((r.fit.model, grid, mc))
            chans = {n: ch.model_dump() for n, ch in r0.channels.items()}
            png = bode(chans, curves, f"AE4320 {g} run: H_p estimates and the three visual models")
            (figdir / f"frf_ae4320_{g}.png").write_bytes(png)
            print(f"(figure: docs/figures/frf_ae4320_{g}.png)\n")


def part4() -> None:
    print("## 4. CPHS2017 (pursuit, plant 1/s): feedforward times plant, H_ff H_c (1: the exact inverse)\n")
    files = sorted(glob.glob(str(DATA / "cphs2017" / "*.csv")))
    if not files:
        print("(../shared/data/cphs2017 absent: skipped)\n")
        return
    print("| trial | omega rad/s | abs(H_ff H_c) | phase deg | SNR dB | crossover rad/s (feedback loop) | phase margin deg |")
    print("|---|---|---|---|---|---|---|")
    for f in files:
        r = frf_records([read_record(f)], [f])
        c = r.channels["H_ff"]
        me = r.margins["estimate"]
        idx = [i for i, fo in enumerate(c.forcing) if fo == "ft"][:3]
        for k, i in enumerate(idx):
            q = complex(c.re[i], c.im[i]) / (1j * c.omega[i])
            cross = f"{me.crossover_frequency:.2f}" if k == 0 and me and me.crossover_frequency else ""
            pm = f"{me.phase_margin:.1f}" if k == 0 and me and me.phase_margin is not None else ""
            print(f"| {Path(f).name[3:18] + Path(f).name[-9:-4] if k == 0 else ''} | {c.omega[i]:.3f} | {abs(q):.2f} | "
                  f"{np.degrees(np.angle(q)):+.0f} | {c.snr_db[i]:.1f} | {cross} | {pm} |")
    print()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="5 realizations instead of 20")
    ap.add_argument("--figures", action="store_true", help="write docs/figures/frf_ae4320_*.png")
    a = ap.parse_args()
    figdir = None
    if a.figures:
        figdir = ROOT / "docs" / "figures"
        figdir.mkdir(exist_ok=True)
    part1()
    part1b()
    part2(5 if a.quick else 20)
    part3(figdir)
    part4()
    return 0


if __name__ == "__main__":
    sys.exit(main())
