"""diagnose on held-out real pursuit trials: CPHS2017 subjects other than dp (dp's 4 trials are in
../shared/data/cphs2017 and were used while building diagnose).

Convert first (benchmarks/cphs2017_convert.py). Each trial is diagnosed from a feedback-only model
(visual-lead) with display pursuit and no motion: target_feedforward should be named first, VAF
should rise by 10 points or more, and no effect that the experiment rules out (motion_feedback)
may be named. Prints one row per trial and the summary.
Targets (issue 11): target_feedforward first in >= 90 %, median VAF gain >= 10 points, no impossible effect.

Run: python benchmarks/validate_cphs2017.py DIR [--model visual-lead] [--workers 2] [--max-steps 1]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one BLAS thread per worker: threads fighting on 2 cores halve the speed

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from pilotsim.diagnose import diagnose
from pilotsim.effects import exclusion_reason, get_effect
from pilotsim.io import read_record


def case(path: str, model: str, max_steps: int):
    t0 = time.perf_counter()
    d = diagnose(read_record(path), model, max_steps=max_steps, display="pursuit", motion=False)
    s0 = d.steps[0]
    ff = next((c for c in s0.candidates if c.effect == "target_feedforward"), None)
    impossible = [n for n in d.named_effects if exclusion_reason(get_effect(n), d.experiment)]
    return (Path(path).name, d.named_effects, s0.vaf, d.steps[1].vaf if len(d.steps) > 1 else s0.vaf,
            s0.family_p, ff.p_adjusted if ff else None, ff.lr_p if ff else None, ff.vaf if ff else None,
            ff.named_by if ff else None, impossible, [e.effect for e in d.excluded], time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("folder")
    ap.add_argument("--model", default="visual-lead")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--max-steps", type=int, default=1)
    ap.add_argument("--include-dp", action="store_true", help="also subject dp (not held out)")
    args = ap.parse_args()
    files = sorted(str(p) for p in Path(args.folder).glob("*.csv") if args.include_dp or not p.name.startswith("dp_"))
    t0 = time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(case, files, [args.model] * len(files), [args.max_steps] * len(files)))
    print(f"{len(rows)} trials, base model {args.model}, display pursuit, no motion, {time.time() - t0:.0f} s")
    print(f"{'trial':<58} {'named':<34} {'VAF 0':>6} {'VAF 1':>6} {'fam p':>8} {'FF p':>8} {'FF LR p':>8} {'by':>10} {'s':>5}")
    for r in rows:
        print(f"{r[0][:58]:<58} {','.join(r[1]) or '-':<34} {r[2]:6.1f} {r[3]:6.1f} {r[4]:8.2g} "
              f"{r[5] if r[5] is None else format(r[5], '.2g'):>8} {'-' if r[6] is None else format(r[6], '.2g'):>8} "
              f"{(r[8] or '-')[:10]:>10} {r[11]:5.0f}")
    first = sum(r[1][:1] == ["target_feedforward"] for r in rows)
    gains = np.array([r[3] - r[2] for r in rows])
    bad = [(r[0], r[9]) for r in rows if r[9]]
    print(f"target_feedforward named first: {first}/{len(rows)} = {100 * first / len(rows):.0f} %")
    print(f"VAF gain of step 1, points: median {np.median(gains):.1f}, min {gains.min():.1f}, max {gains.max():.1f}")
    print(f"impossible effects named: {bad or 'none'}; excluded: {sorted(set(sum((r[10] for r in rows), [])))}")
    subjects = sorted({r[0].split('_')[0] for r in rows})
    for s in subjects:
        rs = [r for r in rows if r[0].startswith(s + "_")]
        print(f"  {s}: FF first {sum(r[1][:1] == ['target_feedforward'] for r in rs)}/{len(rs)}, "
              f"VAF gains {', '.join(f'{r[3] - r[2]:.1f}' for r in rs)}")


if __name__ == "__main__":
    main()
