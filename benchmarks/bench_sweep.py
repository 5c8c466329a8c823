"""The paper's full study (7 conditions x 100 realizations, default estimator) end to end:
wall time and peak memory, and memory against the number of realizations.

Targets (issue 4, 2-core machine): under 2 minutes wall time, memory flat in the number of
realizations, under 1 GB peak. Each size runs in a fresh process so peaks do not mix.
Run: python benchmarks/bench_sweep.py [--realizations 25,100] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from pilotsim.sweep import SweepConfig, run_sweep
n, workers, store = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
t0 = time.perf_counter()
s = run_sweep(SweepConfig(realizations=n), store, workers=workers or None, new=True)
wall = time.perf_counter() - t0
me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(json.dumps({"realizations": n, "identifications": s.total, "wall_s": wall,
                  "parent_peak_mb": me, "largest_worker_peak_mb": kids}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--realizations", default="25,100")
    ap.add_argument("--workers", type=int, default=0, help="0: all cores")
    args = ap.parse_args()
    print(f"{'realizations':>12} {'identifications':>15} {'wall s':>8} {'per id ms':>9} {'parent MB':>9} "
          f"{'worker MB':>9} {'total MB':>8}")
    for n in (int(v) for v in args.realizations.split(",")):
        with tempfile.TemporaryDirectory() as d:
            out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(args.workers), f"{d}/s.sqlite"],
                                 capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        workers = args.workers or __import__("os").cpu_count()
        total = r["parent_peak_mb"] + workers * r["largest_worker_peak_mb"]
        print(f"{n:>12} {r['identifications']:>15} {r['wall_s']:8.1f} {1e3 * r['wall_s'] / r['identifications']:9.1f} "
              f"{r['parent_peak_mb']:9.0f} {r['largest_worker_peak_mb']:9.0f} {total:8.0f}")


if __name__ == "__main__":
    main()
