"""How often ``diagnose`` names a sigmoid adaptation of the visual gain first (``gain_adaptation``),
against its size, and whether a linear drift is still named ``gain_drift``.

Each record is simulated by pilotsim's exact scheduled simulator, K_pv following a sigmoid schedule
(``RunConfig(schedule={"K_pv": {"kind": "sigmoid", ...}})``, docs/time-varying.md), pool2011
otherwise at Table 1, the default 20 % remnant, the target alternating between the multisine and
3 deg/s ramps; display pursuit and motion true, so that no candidate is ruled out (all compete).
It is diagnosed from pool2011 (``max_steps`` 1). Per seed, drawn at random:

- the lower of the two levels of K_pv uniform in 0.8-1.2, the higher one ``factor`` times it,
  ``factor`` uniform in FACTOR (the size; ``--factors`` fixes it for the power curve), the change a
  rise or a fall with equal probability (``before`` the lower level or the higher one);
- the midpoint uniform within the window with 20 % of it to spare at either end (24.5-73.6 s of
  the paper's 8.08-90 s window);
- the rate log-uniform in RATE (1/s; 10-90 % of the change within 15 s to 1.5 s).

``--drift``: instead, validate_diagnose.py's gain_drift scenario (K_drift 0.8-0.9, its seeds) with
the adaptation among the candidates: how often the drift is still named and how often the
adaptation takes it.

Run: python benchmarks/validate_adaptation.py [--seeds 40] [--first-seed 0] [--workers 1]
     python benchmarks/validate_adaptation.py --factors 1.2,1.3,1.4,1.5 --seeds 20
     python benchmarks/validate_adaptation.py --drift --seeds 20
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one BLAS thread per worker: threads fighting on 2 cores halve the speed

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pilotsim import defaults
from pilotsim.diagnose import diagnose
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

MS = ForcingSpec(name="multisine")
R3 = ForcingSpec(name="ramp", params={"rate": 3.0})
EXPERIMENT = dict(display="pursuit", motion=True)  # nothing ruled out
LOWER = (0.8, 1.2)  # the lower level of K_pv
FACTOR = (2.5, 3.0)  # the higher level over the lower one (detectable: the power curve in docs/diagnose.md)
RATE = (0.3, 3.0)  # 1/s, log-uniform
SPARE = 0.2  # share of the window left free of the midpoint at either end
RUN = defaults.DURATION  # s, the paper's run (the window its last 81.92 s)


def window() -> tuple[float, float]:
    """The measurement window of the paper's run, (start, end) in s."""
    return RUN - defaults.MEASUREMENT_WINDOW, RUN


def draw(seed: int, factor: float | None = None, factors: tuple[float, float] = FACTOR,
         rates: tuple[float, float] = RATE) -> dict[str, float]:
    """One adaptation: K_pv before and after, midpoint (s) and rate (1/s)."""
    rng = np.random.default_rng([11, seed])
    low = rng.uniform(*LOWER)
    f = rng.uniform(*factors)
    if factor is not None:
        f = factor
    rise = rng.random() < 0.5
    start, end = window()
    span = end - start
    mid = rng.uniform(start + SPARE * span, end - SPARE * span)
    rate = math.exp(rng.uniform(math.log(rates[0]), math.log(rates[1])))
    before, after = (low, low * f) if rise else (low * f, low)
    return {"before": before, "after": after, "midpoint": mid, "rate": rate}


def case(mode: str, seed: int, factor: float | None, factors: tuple[float, float] = FACTOR,
         rates: tuple[float, float] = RATE):
    target = (MS, R3)[seed % 2]
    if mode == "drift":
        k = float(np.random.default_rng([7, seed, sum(map(ord, "gain_drift"))]).uniform(0.8, 0.9))
        truth = {"K_drift": k}
        rec = simulate(RunConfig(seed=1000 + seed, target=target, effects=["gain_drift"], params=truth, **EXPERIMENT))
    else:
        truth = draw(seed, factor, factors, rates)
        rec = simulate(RunConfig(seed=7000 + seed, target=target, schedule={"K_pv": {"kind": "sigmoid", **truth}},
                                 **EXPERIMENT))
    t0 = time.perf_counter()
    d = diagnose(rec, "pool2011", max_steps=1)
    first = d.named_effects[0] if d.named_effects else None
    st = d.steps[0]
    adapt = next((c for c in st.candidates if c.effect == "gain_adaptation"), None)
    fitted = (adapt.parameters if adapt is not None else None) or {}
    beyond = adapt.beyond_p if adapt is not None else None
    return (mode, seed, factor, truth, "MS" if target is MS else "R3.0", first, st.family_p, fitted,
            time.perf_counter() - t0, beyond)


def midpoint_s(fitted: dict[str, float]) -> float:
    """The fitted midpoint in s of the run (mid_adapt is a fraction of the window from its centre;
    the centre is that of the window's samples, as the window time tau of pilotsim.models)."""
    start, end = window()
    n_win = int(round(defaults.MEASUREMENT_WINDOW * defaults.FS))
    centre = start + (n_win - 1) / 2 / defaults.FS
    return centre + fitted["mid_adapt"] * defaults.MEASUREMENT_WINDOW


def _quantiles(ps: list[float | None]) -> str:
    """How many of the p (None: not computed) fall below 0.01, 0.05 and 0.1."""
    got = [p for p in ps if p is not None]
    return (f"{len(got)} computed; below 0.01: {sum(p < .01 for p in got)}, 0.05: {sum(p < .05 for p in got)}, "
            f"0.1: {sum(p < .1 for p in got)}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--factors", default="", help="fixed sizes (higher over lower level) for a power curve")
    ap.add_argument("--drift", action="store_true", help="validate_diagnose's gain_drift scenario instead")
    ap.add_argument("--factor-range", default=",".join(map(str, FACTOR)), help="range of the size drawn")
    ap.add_argument("--rate-range", default=",".join(map(str, RATE)), help="range of the rate drawn, 1/s")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    mode = "drift" if args.drift else "adaptation"
    factors: list[float | None] = [float(f) for f in args.factors.split(",")] if args.factors else [None]
    fr = tuple(float(v) for v in args.factor_range.split(","))
    rr = tuple(float(v) for v in args.rate_range.split(","))
    jobs = [(mode, s, f, fr, rr) for f in factors for s in seeds]
    t0 = time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        res = list(pool.map(case, *zip(*jobs)))
    secs = [r[8] for r in res]
    print(f"{len(res)} diagnoses (seeds {seeds.start}-{seeds.stop - 1}) in {time.time() - t0:.0f} s "
          f"(per diagnosis: median {np.median(secs):.1f} s, max {np.max(secs):.1f} s)")
    if mode == "drift":
        names = [r[5] for r in res]
        print(f"gain_drift scenario: gain_drift named first in {names.count('gain_drift')}/{len(res)}, "
              f"gain_adaptation in {names.count('gain_adaptation')}/{len(res)}, other: "
              f"{[(r[3], r[4], r[5]) for r in res if r[5] not in ('gain_drift', 'gain_adaptation')]}")
        print("  the adaptation's p beyond the drift:", _quantiles([r[9] for r in res]))
        return
    for f in factors:
        rows = [r for r in res if r[2] == f]
        hits = [r for r in rows if r[5] == "gain_adaptation"]
        by = {t: [r[5] == "gain_adaptation" for r in rows if r[4] == t] for t in ("MS", "R3.0")}
        size = (f"factor {f:g}" if f is not None else f"factor {fr[0]:g}-{fr[1]:g}") + f", rate {rr[0]:g}-{rr[1]:g}/s"
        print(f"{size}: gain_adaptation named first in {len(hits)}/{len(rows)} = {100 * len(hits) / len(rows):.0f} %   "
              + "   ".join(f"{t} {sum(h)}/{len(h)}" for t, h in by.items()))
        print("  the adaptation's p beyond the drift:", _quantiles([r[9] for r in rows]))
        errs = [midpoint_s(r[7]) - r[3]["midpoint"] for r in hits]
        if errs:
            print(f"  where named: midpoint error median {np.median(np.abs(errs)):.2f} s, max {np.max(np.abs(errs)):.2f} s")
        for r in rows:
            if r[5] != "gain_adaptation":
                t = r[3]
                print(f"  miss: seed {r[1]} {r[4]} K_pv {t['before']:.2f} -> {t['after']:.2f} at {t['midpoint']:.1f} s, "
                      f"rate {t['rate']:.2f}/s: named {r[5]} (family p {r[6]:.2g}, p beyond the drift "
                      f"{'-' if r[9] is None else f'{r[9]:.2g}'})")


if __name__ == "__main__":
    main()
