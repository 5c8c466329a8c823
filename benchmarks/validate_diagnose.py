"""How often ``diagnose`` names a hidden effect first, and how often it names nothing on clean data.

For each built-in effect, 20 seeds of data in which the effect is hidden (simulated with it), each
seed taking the next of several parameter values and target signals (multisine and 3 deg/s ramps),
diagnosed from a base model without that effect. Clean data (nothing hidden) over 40 seeds. The
gain drift is tested at 80 and 90 % change over the window, the range where it is detectable with
the default remnant; benchmarks/power_diagnose.py measures the rate below it (15 % at 40 %, 85 %
at 60 %, 90 % at 70 %).
Targets (issue 5): the effect named first in >= 95 % of cases; nothing named in >= 95 % of clean cases.

Run: python benchmarks/validate_diagnose.py [--seeds 20] [--workers 2] [--effects a,b]
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pilotsim.diagnose import diagnose
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

MS = ForcingSpec(name="multisine")
R3 = ForcingSpec(name="ramp", params={"rate": 3.0})
LAG_PLANT = dict(model="visual-leadlag", controlled_element="1/s")


def _saturation(share):
    def make(seed, target):
        peak = float(np.max(np.abs(simulate(RunConfig(seed=seed, target=target)).u[-8192:])))
        return RunConfig(seed=seed, target=target, effects=["control_saturation"], params={"u_max": share * peak})
    return make


# effect -> (base model, list of (label, make(seed, target) -> RunConfig))
SCENARIOS = {
    "target_feedforward": ("pool2011", [
        (f"K_ff={k}", lambda s, t, k=k: RunConfig(seed=s, target=t, effects=["target_feedforward"], params={"K_ff": k}))
        for k in (0.5, 0.8)]),
    "motion_feedback": ("visual-lead", [
        (f"K_pm={k}", lambda s, t, k=k: RunConfig(seed=s, target=t, params={"K_pm": k})) for k in (2.0, 4.0)]),
    "visual_lead": ("visual-gain", [
        (f"T_L={v}", lambda s, t, v=v: RunConfig(seed=s, target=t, model="visual-lead", params={"T_L": v}))
        for v in (0.6, 1.0)]),
    "visual_lag": ("visual-lead", [
        (f"T_I={v}", lambda s, t, v=v: RunConfig(seed=s, target=t, **LAG_PLANT,
                                                 params={"K_pv": 2.0, "T_L": 0.4, "T_I": v, "tau_v": 0.3}))
        for v in (1.0, 2.0)]),
    "gain_drift": ("pool2011", [
        (f"K_drift={v}", lambda s, t, v=v: RunConfig(seed=s, target=t, effects=["gain_drift"], params={"K_drift": v}))
        for v in (0.8, 0.9)]),  # below 0.8 it is not reliably detectable: benchmarks/power_diagnose.py
    "control_saturation": ("pool2011", [("u_max=0.4 peak", _saturation(0.4)), ("u_max=0.5 peak", _saturation(0.5))]),
}
CLEAN = [("pool2011", lambda s, t: RunConfig(seed=s, target=t)),
         ("visual-lead", lambda s, t: RunConfig(seed=s, target=t, model="visual-lead"))]


def case(kind: str, name: str, seed: int):
    target = (MS, R3)[seed % 2]
    if kind == "clean":
        base, make = CLEAN[(seed // 2) % len(CLEAN)]
        label = f"{base} data"
    else:
        base, variants = SCENARIOS[name]
        label, make = variants[(seed // 2) % len(variants)]
    rec = simulate(make(1000 + seed, target))
    d = diagnose(rec, base, max_steps=1)
    first = d.named_effects[0] if d.named_effects else None
    return kind, name, seed, label, "MS" if target is MS else "R3.0", first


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
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(case, *zip(*jobs)))
    print(f"{len(results)} diagnoses in {time.time() - t0:.0f} s")
    for e in args.effects.split(","):
        rows = [r for r in results if r[0] == "effect" and r[1] == e]
        hits = sum(r[5] == e for r in rows)
        misses = [(r[3], r[4], r[5]) for r in rows if r[5] != e]
        print(f"{e:>20}: named first in {hits}/{len(rows)} = {100 * hits / len(rows):.0f} %"
              + (f"; misses: {misses}" if misses else ""))
    clean = [r for r in results if r[0] == "clean"]
    quiet = sum(r[5] is None for r in clean)
    alarms = [(r[3], r[4], r[5]) for r in clean if r[5] is not None]
    print(f"{'clean data':>20}: nothing named in {quiet}/{len(clean)} = {100 * quiet / max(len(clean), 1):.0f} %"
          + (f"; named: {alarms}" if alarms else ""))


if __name__ == "__main__":
    main()
