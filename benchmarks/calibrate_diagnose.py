"""How well diagnose's tests are calibrated on data in which nothing is missing.

For each clean record (simulated from the base model itself, default remnant), every candidate's
score z along each of its probes should be standard normal, and each candidate's marginal and
family-wise p-values uniform. Prints, per candidate, the standard deviation of z over the records
(1 when the colour is allowed for exactly), the share of marginal p below 0.05 and 0.01, and the
share of records in which anything would be named at alpha 0.05 and 0.01 (the false-alarm rate).

Run: python benchmarks/calibrate_diagnose.py [--seeds 100] [--workers 2] [--model pool2011]
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pilotsim.diagnose import candidate_effects, context_for, fit, signature
from pilotsim.effects import get_effect
from pilotsim.models import get_model
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

NOISE_FREE = os.environ.get("MEASURED") is None
TARGETS = {"MS": ForcingSpec(name="multisine"), "R3.0": ForcingSpec(name="ramp", params={"rate": 3.0})}


def case(model: str, seed: int, target: str):
    rec = simulate(RunConfig(seed=5000 + seed, model=model, target=TARGETS[target]))
    base = fit(get_model(model), rec, None, [], seed, "auto")
    ctx = context_for(rec, None, None, base.problem)
    names = candidate_effects(base.model, rec, None)
    clean = signature.noise_free(base, ctx) if NOISE_FREE else None
    sigs = [signature.signatures(base, get_effect(n), get_effect(n).extend(base.model, ctx), ctx, clean)
            for n in names]
    return signature.score_tests(base, sigs, seed=seed, return_z=True, record=clean)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--model", default="pool2011")
    ap.add_argument("--target", default="MS,R3.0")
    args = ap.parse_args()
    targets = args.target.split(",")
    jobs = [(args.model, s, targets[s % len(targets)]) for s in range(args.seeds)]
    t0 = time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(case, *zip(*jobs)))
    print(f"{len(results)} clean {args.model} records ({', '.join(targets)}) in {time.time() - t0:.0f} s")
    names = [c["effect"] for c in results[0]]
    print(f"{'candidate':>20} {'sd(z)':>6} {'p<.05':>6} {'p<.01':>6} {'adj<.05':>7} {'adj<.01':>7}")
    for i, name in enumerate(names):
        z = np.concatenate([res[i]["z_all"] for res in results])
        p = np.array([res[i]["p_value"] for res in results])
        a = np.array([res[i]["p_adjusted"] for res in results])
        print(f"{name:>20} {np.std(z):6.2f} {np.mean(p < .05):6.2f} {np.mean(p < .01):6.2f} "
              f"{np.mean(a < .05):7.2f} {np.mean(a < .01):7.2f}")
    min_adj = np.array([min(c["p_adjusted"] for c in res) for res in results])
    print(f"{'anything named':>20} {'':>6} {'':>6} {'':>6} {np.mean(min_adj < .05):7.2f} {np.mean(min_adj < .01):7.2f}")


if __name__ == "__main__":
    main()
