"""How well diagnose is calibrated on data in which nothing is missing: its false-alarm rates.

For each clean record (simulated from the base model itself, default remnant, display pursuit and
motion, so that every candidate is tested), the whole diagnosis is run (max_steps 1, alpha 0.01).
Printed per candidate: the share of records with the score test's marginal p and family-wise
adjusted p below 0.05 and 0.01, and the same for the family-wise p of the refit's likelihood ratio
(``lr_p``, computed for every candidate whether or not the fallback would use it: its calibration
on its own). Then the family-wise false-alarm rates: the score test alone (at 0.05 and 0.01), the
fallback alone (a refit removing >= 10 % of the residual power with lr_p below alpha), and the
whole procedure (anything named by diagnose at alpha 0.01). Target (issue 11): within 1.5 x alpha.

Run: python benchmarks/calibrate_diagnose.py [--seeds 100] [--workers 2] [--model pool2011]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one BLAS thread per worker: threads fighting on 2 cores halve the speed

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pilotsim.diagnose import LARGE_GAIN, diagnose
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

TARGETS = {"MS": ForcingSpec(name="multisine"), "R3.0": ForcingSpec(name="ramp", params={"rate": 3.0})}


def case(model: str, seed: int, target: str):
    rec = simulate(RunConfig(seed=5000 + seed, model=model, target=TARGETS[target], display="pursuit", motion=True))
    d = diagnose(rec, model, max_steps=1, seed=seed)
    st = d.steps[0]
    rows = {c.effect: (c.p_value, c.p_adjusted, c.lr_p if c.lr_p is not None else 1.0,
                       c.cost is not None and c.cost <= (1 - LARGE_GAIN) * st.cost) for c in st.candidates}
    return rows, d.named_effects[:1]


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
    names = sorted(results[0][0])
    print(f"{'candidate':>20} {'p<.05':>6} {'p<.01':>6} {'adj<.05':>7} {'adj<.01':>7} {'LR p<.05':>8} {'LR p<.01':>8}"
          f" {'large':>6}")
    for name in names:
        a = np.array([res[0][name] for res in results], float)
        print(f"{name:>20} {np.mean(a[:, 0] < .05):6.2f} {np.mean(a[:, 0] < .01):6.2f} {np.mean(a[:, 1] < .05):7.2f} "
              f"{np.mean(a[:, 1] < .01):7.2f} {np.mean(a[:, 2] < .05):8.2f} {np.mean(a[:, 2] < .01):8.2f}"
              f" {np.mean(a[:, 3]):6.2f}")
    score = np.array([min(v[1] for v in res[0].values()) for res in results])
    fallback = np.array([any(v[3] and v[2] < .01 for v in res[0].values()) for res in results])
    named = np.array([bool(res[1]) for res in results])
    print(f"family-wise false alarms: score test {np.mean(score < .05):.3f} at 0.05, {np.mean(score < .01):.3f} at 0.01; "
          f"likelihood-ratio fallback alone {np.mean(fallback):.3f} at 0.01; "
          f"whole diagnosis (anything named, alpha 0.01) {np.mean(named):.3f} = {named.sum()}/{named.size}")


if __name__ == "__main__":
    main()
