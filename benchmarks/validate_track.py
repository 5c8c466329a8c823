"""How well ``pilotsim track`` follows a changing pilot, how honest its bands are, and how it
compares with the recursive-ARX baseline on the same data (issue 20).

pool2011 in the paper's MS condition, the default 20 % remnant, each realization seeded apart:

- ``--step``: K_pv steps from 1.2 to 1.8 at 50 s (and, held out, K_pm from 4.0 to 2.5 at 40 s; and
  K_pv changes by a sigmoid from 1.2 to 1.8, midpoint 50 s, rate 1/s, compared with Zaal's sigmoid
  fit of the same record, which assumes the shape).
  Per realization the smoothed and filtered estimates at 1, 2, 4 and 8 s after the step; the share
  within 10 % of the new value 4 s after it; the mean over realizations and when it gets within
  10 %; and the noise floor: the standard deviation with which 4 s of data determine the new value
  even with the step's time known (the tracker's own information per second).
- (with ``--step``) the controlled element switches from 4/s^2 to 8/s^2 at 45 s and the pilot halves
  both gains there (K_pv 1.2 -> 0.6, K_pm 4.0 -> 2.0): the same measures for K_pv and K_pm.
- ``--coverage``: time-invariant records: the share of blocks whose 95 % band covers the truth, per
  parameter (smoothed and filtered), with its standard error over records; the mean of the
  neuromuscular estimates of the tracker and of recursive ARX against the truth (the bias).
- ``--speed``: seconds per tracked 90 s run (baseline included), median of ``--speed`` runs.

Run: python benchmarks/validate_track.py [--step N] [--coverage N] [--speed N] [--workers 2]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pilotsim.records import RunConfig
from pilotsim.simulate import simulate
from pilotsim.track import track

TRUTH = {"K_pv": 1.2, "T_L": 0.6, "K_pm": 4.0, "tau_v": 0.25, "tau_m": 0.2, "omega_nm": 11.5, "zeta_nm": 0.3}
STEPS = {
    "step K_pv": (dict(schedule={"K_pv": {"kind": "step", "before": 1.2, "after": 1.8, "time": 50.0}}),
                  50.0, {"K_pv": 1.8}),
    "step K_pm (held out)": (dict(schedule={"K_pm": {"kind": "step", "before": 4.0, "after": 2.5, "time": 40.0}}),
                             40.0, {"K_pm": 2.5}),
    "sigmoid K_pv (rate 1/s)": (dict(schedule={"K_pv": {"kind": "sigmoid", "before": 1.2, "after": 1.8,
                                                        "midpoint": 50.0, "rate": 1.0}}), 50.0, {"K_pv": 1.8}),
    "switch 4/s^2 -> 8/s^2": (dict(schedule={"K_pv": {"kind": "step", "before": 1.2, "after": 0.6, "time": 45.0},
                                             "K_pm": {"kind": "step", "before": 4.0, "after": 2.0, "time": 45.0}},
                                   switch={"time": 45.0, "controlled_element": "8/s^2"}), 45.0,
                              {"K_pv": 0.6, "K_pm": 2.0}),
}
AFTER = (1.0, 2.0, 4.0, 8.0)


def _step_case(args):
    name, seed, ratio = args
    config, t_step, new = STEPS[name]
    rec = simulate(RunConfig(seed=7000 + seed, remnant_ratio=ratio, **config))
    res = track(rec)
    t = np.asarray(res.t)
    out = {}
    for p, value in new.items():
        row = {}
        for kind in ("smoothed", "filtered"):
            v = np.asarray(getattr(res, kind)[p].value)
            row[kind] = [float(np.interp(t_step + a, t, v)) for a in AFTER]
        b = res.baseline
        vals = np.array([np.nan if x is None else x for x in b.values.get(p, [])], float) if b else np.array([])
        row["arx"] = [float(np.interp(t_step + a, b.t, vals)) for a in AFTER] if vals.size else [np.nan] * len(AFTER)
        # (recursive ARX reads no gain of a channel with sensor dynamics: K_pm is nan there)
        # the noise floor: the start's information per second, 4 s of it
        if "sigmoid" in name:  # Zaal's sigmoid fit of the same record, for comparison
            from pilotsim.identify import identify
            from pilotsim.schedule import sigmoid_parts

            fit = identify(rec, time_varying=[p])
            e = fit.estimates
            s_of = [float(sigmoid_parts(np.array([t_step + a]), e[f"{p}.midpoint"], e[f"{p}.rate"])[0][0])
                    for a in AFTER]
            row["sigmoid fit"] = [e[f"{p}.before"] + (e[f"{p}.after"] - e[f"{p}.before"]) * x for x in s_of]
        row["floor4"] = float(res.start.std_errors_robust[p] * np.sqrt(res.start.window / 4.0))
        row["jump"] = any(p in j.changes and abs(j.t - t_step) <= 2.0 for j in res.jumps)
        row["other_jumps"] = len({round(j.t, 3) for j in res.jumps if abs(j.t - t_step) > 2.0})  # jumps elsewhere
        out[p] = row
    return out, res.seconds


def run_steps(n: int, workers: int, ratio: float) -> None:
    for name, (config, t_step, new) in STEPS.items():
        t0 = time.perf_counter()
        with ProcessPoolExecutor(workers) as ex:
            rows = list(ex.map(_step_case, [(name, s, ratio) for s in range(n)]))
        print(f"\n{name} (remnant {ratio:g}): {n} realizations, {time.perf_counter() - t0:.0f} s, median {np.median([r[1] for r in rows]):.2f} s "
              "per track")
        for p, value in new.items():
            print(f"  {p} -> {value}; noise floor of 4 s of data: sd {np.mean([r[0][p]['floor4'] for r in rows]):.3f} "
                  f"({100 * np.mean([r[0][p]['floor4'] for r in rows]) / value:.0f} % of the new value)")
            print(f"    a jump found in {p} within 2 s of the change: {np.mean([r[0][p]['jump'] for r in rows]):.2f}; "
                  f"jumps more than 2 s away per record {np.mean([r[0][p]['other_jumps'] for r in rows]):.2f}")
            for kind in ("smoothed", "filtered", "arx", "sigmoid fit"):
                if kind not in rows[0][0][p]:
                    continue
                a = np.array([r[0][p][kind] for r in rows])  # (n, len(AFTER))
                within = np.abs(a - value) <= 0.1 * value
                if not np.any(np.isfinite(a)):
                    continue
                mean = np.nanmean(a, axis=0)
                print(f"    {kind:9s} mean at +" + ", +".join(f"{d:g} s {m:.3f}" for d, m in zip(AFTER, mean))
                      + f"; within 10 % at +4 s: {np.mean(within[:, 2]):.2f}; mean within 10 % at +4 s: "
                      f"{abs(mean[2] - value) <= 0.1 * value}")


def _coverage_case(args):
    seed, ratio = args
    rec = simulate(RunConfig(seed=8000 + seed, remnant_ratio=ratio))
    res = track(rec)
    cov = {}
    for kind in ("smoothed", "filtered"):
        tr = getattr(res, kind)
        cov[kind] = {p: float(np.mean(np.abs(np.asarray(tr[p].value) - TRUTH[p]) <= 1.96 * np.asarray(tr[p].std)))
                     for p in res.parameters}
    nm = {p: float(np.mean(res.smoothed[p].value)) for p in res.parameters}
    sd = {p: float(np.mean(res.smoothed[p].std)) for p in res.parameters}
    b = res.baseline
    arx = {p: float(np.nanmean(np.array([np.nan if x is None else x for x in b.values[p]], float)))
           for p in ("omega_nm", "zeta_nm")} if b else {}
    return cov, nm, arx, sd, len(res.jumps)


def run_coverage(n: int, workers: int, ratio: float) -> None:
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers) as ex:
        rows = list(ex.map(_coverage_case, [(s, ratio) for s in range(n)]))
    print(f"\ntime-invariant records (remnant {ratio:g}): {n}, {time.perf_counter() - t0:.0f} s; records with a (false) jump: "
          f"{np.mean([r[4] > 0 for r in rows]):.3f}")
    for kind in ("smoothed", "filtered"):
        print(f"  {kind} 95 % band covers the truth (share of blocks; +- se over records):")
        for p in TRUTH:
            c = np.array([r[0][kind][p] for r in rows])
            print(f"    {p:9s} {c.mean():.3f} +- {c.std(ddof=1) / np.sqrt(n):.3f}")
    print("  the smoothed estimate (time average per record) across records:")
    for p in TRUTH:
        est = np.array([r[1][p] for r in rows])
        sd = np.array([r[3][p] for r in rows])
        print(f"    {p:9s} bias {100 * (est.mean() / TRUTH[p] - 1):+.1f} % ({(est.mean() - TRUTH[p]) / est.std(ddof=1):+.2f} sd); "
              f"mean band sd / sd across records {sd.mean() / est.std(ddof=1):.2f} (+- {1 / np.sqrt(2 * (n - 1)):.2f})")
    for p in ("omega_nm", "zeta_nm"):
        tr = np.array([r[1][p] for r in rows])
        ax = np.array([r[2].get(p, np.nan) for r in rows])
        print(f"  {p}: truth {TRUTH[p]}; tracker mean {tr.mean():.3f} +- {tr.std(ddof=1) / np.sqrt(n):.3f} "
              f"({100 * (tr.mean() / TRUTH[p] - 1):+.1f} %); recursive ARX {np.nanmean(ax):.3f} +- "
              f"{np.nanstd(ax, ddof=1) / np.sqrt(np.sum(np.isfinite(ax))):.3f} ({100 * (np.nanmean(ax) / TRUTH[p] - 1):+.1f} %)")


def run_speed(n: int) -> None:
    kinds = {"constant": {}, "step K_pv": STEPS["step K_pv"][0], "sigmoid K_pv": STEPS["sigmoid K_pv (rate 1/s)"][0],
             "switch": STEPS["switch 4/s^2 -> 8/s^2"][0]}
    print(f"\nspeed: tracked 90 s runs (7 parameters, baseline included), {n} of each kind:")
    for kind, config in kinds.items():
        secs = []
        for s in range(n):
            rec = simulate(RunConfig(seed=9000 + s, **config))
            t0 = time.perf_counter()
            track(rec)
            secs.append(time.perf_counter() - t0)
        print(f"  {kind:13s} median {np.median(secs):.2f} s, max {np.max(secs):.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--step", type=int, default=0)
    ap.add_argument("--coverage", type=int, default=0)
    ap.add_argument("--speed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--remnant-ratio", type=float, default=0.2, help="of every record (default 0.2)")
    args = ap.parse_args()
    if args.speed:
        run_speed(args.speed)
    if args.step:
        run_steps(args.step, args.workers, args.remnant_ratio)
    if args.coverage:
        run_coverage(args.coverage, args.workers, args.remnant_ratio)


if __name__ == "__main__":
    main()
