"""Detection rate of ``diagnose`` against the size of a hidden effect (its power curve).

For each value of one effect parameter, SEEDS records (multisine and 3 deg/s ramps alternating)
with the effect hidden, diagnosed from the base model of benchmarks/validate_diagnose.py; prints
how often the effect is named first.

Run: python benchmarks/power_diagnose.py gain_drift K_drift 0.2,0.4,0.6,0.8 [--seeds 20]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one BLAS thread per worker: threads fighting on 2 cores halve the speed

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from pilotsim.diagnose import diagnose
from pilotsim.records import RunConfig
from pilotsim.simulate import simulate

from validate_diagnose import EXPERIMENT, LAG_PLANT, MS, R3, SCENARIOS


def config(effect: str, key: str, value: float, seed: int, target) -> RunConfig:
    if effect == "motion_feedback":
        return RunConfig(seed=seed, target=target, params={key: value}, **EXPERIMENT)
    if effect == "visual_lead":
        return RunConfig(seed=seed, target=target, model="visual-lead", params={key: value}, **EXPERIMENT)
    if effect == "visual_lag":
        return RunConfig(seed=seed, target=target, **LAG_PLANT, params={"K_pv": 2.0, "T_L": 0.4, "tau_v": 0.3, key: value}, **EXPERIMENT)
    return RunConfig(seed=seed, target=target, effects=[effect], params={key: value}, **EXPERIMENT)


def case(effect: str, key: str, value: float, seed: int):
    target = (MS, R3)[seed % 2]
    d = diagnose(simulate(config(effect, key, value, 3000 + seed, target)), SCENARIOS[effect][0], max_steps=1)
    return value, "MS" if target is MS else "R3.0", (d.named_effects or [None])[0] == effect


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("effect")
    ap.add_argument("parameter")
    ap.add_argument("values")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    args = ap.parse_args()
    values = [float(v) for v in args.values.split(",")]
    jobs = [(args.effect, args.parameter, v, s) for v in values for s in range(args.seeds)]
    t0 = time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        res = list(pool.map(case, *zip(*jobs)))
    print(f"{len(res)} diagnoses in {time.time() - t0:.0f} s; {args.effect} named first, by {args.parameter}:")
    for v in values:
        rows = [r for r in res if r[0] == v]
        by = {t: [r[2] for r in rows if r[1] == t] for t in ("MS", "R3.0")}
        hits = sum(r[2] for r in rows)
        print(f"  {args.parameter} = {v:<6g} {hits:>3}/{len(rows)} = {100 * hits / len(rows):3.0f} %   "
              + "   ".join(f"{t} {sum(h)}/{len(h)}" for t, h in by.items()))


if __name__ == "__main__":
    main()
