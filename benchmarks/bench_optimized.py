"""The designed condition OPT of examples/design/optimized.toml against the paper's best condition (Rinf),
both run in the same sweep, for several seeds: Monte-Carlo mean relative std over the 7 pool2011
parameters, per-parameter changes, and the variances of the forcing functions.

Target (issue 9): OPT's Monte-Carlo mean relative std at least 15 % below Rinf's, with target and
disturbance variance no higher.

It also looks for failed identifications: a fit whose tau_m is more than 6 robust standard deviations
from the condition's median is refitted by least squares started from the true parameters; where that
refit reaches a lower cost, the estimator stopped in a local minimum (a failure of the estimator, not
of the experiment), and the statistics are also shown without those fits. The truth is used here only
to diagnose the estimator, never by pilotsim itself.

Run: python benchmarks/bench_optimized.py [--seeds 0,1,2] [--stores a.sqlite,b.sqlite,...] [--workers N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "design" / "optimized.toml"


def failed_fits(config, rows, condition):
    """Realizations whose fit stopped in a local minimum (a refit from the truth reaches a lower cost)."""
    from scipy.optimize import least_squares

    from pilotsim.identify.problem import Problem
    from pilotsim.models import get_model
    from pilotsim.simulate import simulate

    model = get_model(config.run.model)
    x = np.array([r["estimates"]["tau_m"] for r in rows])
    med = np.median(x)
    mad = 1.4826 * np.median(np.abs(x - med))
    out = []
    for r in rows:
        if abs(r["estimates"]["tau_m"] - med) <= 6 * mad:
            continue
        pb = Problem(simulate(config.condition_run(condition).model_copy(update={"seed": r["seed"]})), model)
        sol = least_squares(pb.residuals, model.nominal, jac=lambda t: -pb.jacobian(t), bounds=(model.lower, model.upper))
        if pb.cost(sol.x) < r["cost"] * 0.99:
            out.append((r["realization"], r["estimates"]["tau_m"], r["cost"], float(pb.cost(sol.x))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--stores", help="existing stores of this config, one per seed (comma-separated)")
    ap.add_argument("--workers", type=int, default=0)
    args = ap.parse_args()

    from pilotsim.design import predict_run
    from pilotsim.store import Store
    from pilotsim.sweep import SweepConfig, run_sweep

    config = SweepConfig(**tomllib.loads(CONFIG.read_text()))
    runs = config.check()
    pred = {c: predict_run(runs[c]) for c in runs}
    opt, ref = config.names()
    print(f"{CONFIG.relative_to(ROOT)}: {opt} against {ref}")
    print(f"variances over the window, deg^2: target {pred[opt].target_variance:.4g} ({ref} "
          f"{pred[ref].target_variance:.4g}), disturbance {pred[opt].disturbance_variance:.4g} "
          f"({ref} {pred[ref].disturbance_variance:.4g})")
    print(f"predicted mean relative std: {opt} {pred[opt].mean_rel_std_pct:.2f} %, {ref} "
          f"{pred[ref].mean_rel_std_pct:.2f} % ({100 * (1 - pred[opt].mean_rel_std_pct / pred[ref].mean_rel_std_pct):.1f} % lower)")
    seeds = [int(s) for s in args.seeds.split(",")]
    stores = args.stores.split(",") if args.stores else [None] * len(seeds)
    tmp = tempfile.TemporaryDirectory()
    all_ok = True
    for seed, store in zip(seeds, stores):
        if store is None:
            store = Path(tmp.name) / f"s{seed}.sqlite"
            t0 = time.perf_counter()
            run_sweep(config.model_copy(update={"seed": seed}), store, workers=args.workers or None, new=True)
            took = f"{time.perf_counter() - t0:.0f} s"
        else:
            took = "existing store"
        with Store.open(store) as s:
            rows = list(s.rows())
            if s.meta("config")["seed"] != seed:
                raise SystemExit(f"{store} is not of seed {seed}")
        names = list(pred[opt].parameters)
        truth = {k: pred[opt].parameters[k].true for k in names}
        stats = {}
        for c in (opt, ref):
            rs = [r for r in rows if r["condition"] == c]
            fails = failed_fits(config, rs, c)
            bad = {f[0] for f in fails}
            for label, keep in (("all", rs), ("clean", [r for r in rs if r["realization"] not in bad])):
                sd = {k: 100 * np.std([r["estimates"][k] for r in keep], ddof=1) / abs(truth[k]) for k in names}
                stats[(c, label)] = (sd, float(np.mean(list(sd.values()))), len(keep))
            stats[(c, "fails")] = fails
        print(f"\nseed {seed} ({took}): 2 x {len(rows) // 2} identifications")
        for label in ("all", "clean"):
            so, mo, no = stats[(opt, label)]
            sr, mr, nr = stats[(ref, label)]
            gain = 100 * (1 - mo / mr)
            ok = gain >= 15
            if label == "all":
                all_ok &= ok
            print(f"  {label:5s} fits: {opt} {mo:.2f} % (n={no}), {ref} {mr:.2f} % (n={nr}): {gain:+.1f} % lower "
                  f"[{'>= 15 %: yes' if ok else '>= 15 %: NO'}]")
            print("        " + ", ".join(f"{k} {sr[k]:.2f} -> {so[k]:.2f} ({100 * (so[k] / sr[k] - 1):+.0f} %)"
                                          for k in names))
        for c in (opt, ref):
            for real, tau, cost, better in stats[(c, "fails")]:
                print(f"  estimator failure: {c} realization {real}: tau_m {tau:.3f}, cost {cost:.4g}; "
                      f"a refit from the truth reaches {better:.4g}")
    tmp.cleanup()
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
