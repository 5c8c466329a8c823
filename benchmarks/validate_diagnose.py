"""How often ``diagnose`` names a hidden effect first, and how often it names nothing on clean data.

For each built-in effect, 20 seeds of data in which the effect is hidden (simulated with it), with
*all* of the effect's parameters drawn at random (per seed) within physically meaningful ranges at
the documented detectable size, the target alternating between the multisine and 3 deg/s ramps,
diagnosed from a base model without that effect. Clean data (nothing hidden) over 40 seeds, half
pool2011, half visual-lead. Every record says display pursuit and motion true, so no candidate is
ruled out by the experiment (the hardest case: all compete). The gain drift is drawn from 80-90 %
change over the window, the range where it is detectable with the default remnant;
benchmarks/power_diagnose.py measures the rate below it.
Targets (issue 11): each effect named first in >= 90 % of cases; nothing named in >= 95 % of clean
cases at alpha 0.01.

Run: python benchmarks/validate_diagnose.py [--seeds 20] [--clean-seeds 40] [--workers 2] [--effects a,b]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one BLAS thread per worker: threads fighting on 2 cores halve the speed

import argparse
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from pilotsim.diagnose import diagnose
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

MS = ForcingSpec(name="multisine")
R3 = ForcingSpec(name="ramp", params={"rate": 3.0})
LAG_PLANT = dict(model="visual-leadlag", controlled_element="1/s")
EXPERIMENT = dict(display="pursuit", motion=True)  # nothing ruled out

# effect -> (base model, ranges of the hidden parameters, make(seed, target, drawn) -> RunConfig)
RANGES = {
    "target_feedforward": {"K_ff": (0.5, 1.0), "omega_ff": (3.0, 20.0), "tau_ff": (0.0, 0.4)},
    "motion_feedback": {"K_pm": (2.0, 5.0), "tau_m": (0.1, 0.4)},
    "visual_lead": {"T_L": (0.5, 1.2), "tau_v": (0.2, 0.35)},
    "visual_lag": {"T_I": (1.0, 3.0), "T_L": (0.2, 0.6), "tau_v": (0.2, 0.35)},
    "gain_drift": {"K_drift": (0.8, 0.9)},  # below 0.8 it is not reliably detectable: power_diagnose.py
    "control_saturation": {"share": (0.4, 0.5)},  # u_max as a share of the peak |u| without the limit
}


def _saturation(seed, target, p):
    peak = float(np.max(np.abs(simulate(RunConfig(seed=seed, target=target)).u[-8192:])))
    return RunConfig(seed=seed, target=target, effects=["control_saturation"], params={"u_max": p["share"] * peak},
                     **EXPERIMENT)


SCENARIOS = {
    "target_feedforward": ("pool2011", lambda s, t, p: RunConfig(seed=s, target=t, effects=["target_feedforward"],
                                                                 params=p, **EXPERIMENT)),
    "motion_feedback": ("visual-lead", lambda s, t, p: RunConfig(seed=s, target=t, params=p, **EXPERIMENT)),
    "visual_lead": ("visual-gain", lambda s, t, p: RunConfig(seed=s, target=t, model="visual-lead", params=p,
                                                             **EXPERIMENT)),
    "visual_lag": ("visual-lead", lambda s, t, p: RunConfig(seed=s, target=t, **LAG_PLANT,
                                                            params={"K_pv": 2.0, **p}, **EXPERIMENT)),
    "gain_drift": ("pool2011", lambda s, t, p: RunConfig(seed=s, target=t, effects=["gain_drift"], params=p,
                                                         **EXPERIMENT)),
    "control_saturation": ("pool2011", _saturation),
}
CLEAN = [("pool2011", lambda s, t: RunConfig(seed=s, target=t, **EXPERIMENT)),
         ("visual-lead", lambda s, t: RunConfig(seed=s, target=t, model="visual-lead", **EXPERIMENT))]


def draw(name: str, seed: int) -> dict[str, float]:
    rng = np.random.default_rng([7, seed, sum(map(ord, name))])
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES[name].items()}


def case(kind: str, name: str, seed: int):
    target = (MS, R3)[seed % 2]
    if kind == "clean":
        base, make = CLEAN[(seed // 2) % len(CLEAN)]
        label = f"{base} data"
        rec = simulate(make(1000 + seed, target))
    else:
        base, make = SCENARIOS[name]
        p = draw(name, seed)
        label = ", ".join(f"{k}={v:.2f}" for k, v in p.items())
        rec = simulate(make(1000 + seed, target, p))
    t0 = time.perf_counter()
    d = diagnose(rec, base, max_steps=1)
    first = d.named_effects[0] if d.named_effects else None
    how = d.steps[0].candidates and next((c.named_by for c in d.steps[0].candidates if c.named_by), None)
    return kind, name, seed, label, "MS" if target is MS else "R3.0", first, how, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--clean-seeds", type=int, default=40)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--effects", default=",".join(SCENARIOS))
    args = ap.parse_args()
    jobs = [("effect", e, s) for e in args.effects.split(",") for s in range(args.seeds)]
    jobs += [("clean", "none", s) for s in range(args.clean_seeds)]
    t0 = time.time()
    results = []
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(case, *job) for job in jobs]
        for f in as_completed(futures):
            results.append(f.result())
            print("  done:", results[-1], flush=True)  # partial results survive an interrupted run
    secs = [r[7] for r in results]
    print(f"{len(results)} diagnoses in {time.time() - t0:.0f} s (per diagnosis: median {np.median(secs):.1f} s, "
          f"max {np.max(secs):.1f} s)")
    for e in args.effects.split(","):
        rows = [r for r in results if r[0] == "effect" and r[1] == e]
        hits = sum(r[5] == e for r in rows)
        misses = [(r[3], r[4], r[5]) for r in rows if r[5] != e]
        boot = sum(r[6] == "likelihood ratio" for r in rows if r[5] == e)
        print(f"{e:>20}: named first in {hits}/{len(rows)} = {100 * hits / len(rows):.0f} % ({boot} by the likelihood ratio)"
              + (f"; misses: {misses}" if misses else ""))
    clean = [r for r in results if r[0] == "clean"]
    quiet = sum(r[5] is None for r in clean)
    alarms = [(r[3], r[4], r[5], r[6]) for r in clean if r[5] is not None]
    print(f"{'clean data':>20}: nothing named in {quiet}/{len(clean)} = {100 * quiet / max(len(clean), 1):.0f} %"
          + (f"; named: {alarms}" if alarms else ""))


if __name__ == "__main__":
    main()
