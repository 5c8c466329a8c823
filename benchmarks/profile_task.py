"""Where one sweep task's time goes: simulation, the stages of the ``fast`` fit, the statistics,
and a cold process's imports. CPU time per stage (``time.process_time``, one BLAS thread, median
over records of the paper's conditions), so that other load on a shared machine inflates the
numbers less than wall time would; a cold ``pilotsim identify`` process is timed as wall time.

Run: python benchmarks/profile_task.py [--records 20]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--records", type=int, default=20)
    args = ap.parse_args()
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", "import pilotsim.identify, pilotsim.simulate, pilotsim.sweep"],
                         capture_output=True)
    cold_import = time.perf_counter() - t0
    assert out.returncode == 0, out.stderr

    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from pilotsim.identify import Problem, fast, identify, result_for
    from pilotsim.models import get_model
    from pilotsim.records import ForcingSpec, RunConfig
    from pilotsim.simulate import simulate

    targets = [ForcingSpec(name="multisine", params={"table": "target"}), ForcingSpec(name="zero"),
               ForcingSpec(name="ramp", params={"rate": 0.5}), ForcingSpec(name="ramp", params={"rate": 3.0}),
               ForcingSpec(name="step")]
    model = get_model("pool2011")
    identify(simulate(RunConfig(seed=99)))  # warm
    t: dict[str, list[float]] = {}
    evals, n_basins = [], []

    def clock(name, f, *a):
        c0 = time.process_time()
        out = f(*a)
        t.setdefault(name, []).append(time.process_time() - c0)
        return out

    for i in range(args.records):
        rec = clock("simulate", simulate, RunConfig(seed=100 + i, target=targets[i % len(targets)]))
        problem = clock("problem setup", Problem, rec, model)
        # fast.fit_fast's stages (fast.search = search_problems + screen + batch_levenberg_marquardt),
        # timed one by one
        short, coarse = clock("fit: search problems", fast.search_problems, problem)
        cands = clock("fit: screening", fast.screen, coarse, i, fast.N_SCREEN)
        starts = np.array([th for _, th in cands[:fast.N_REFINE]])
        thetas, costs, _ = clock("fit: search", fast.batch_levenberg_marquardt, coarse, starts, fast.SHORT_NFEV,
                                 fast.SEARCH_FTOL, fast.MERGE)
        basins = clock("fit: close basins", fast.close_basins, problem, short, thetas, costs)
        n_basins.append(len(basins))
        finals = [clock("fit: solve full rate", fast.solve, problem, th) for th in basins]
        if len(finals) > 1:  # the solve stage of such a fit is the sum of its solves
            t["fit: solve full rate"][-len(finals):] = [sum(t["fit: solve full rate"][-len(finals):])]
        theta, ok = finals[int(np.argmin([problem.cost(th) for th, _ in finals]))]
        evals.append(problem.n_evaluations)
        clock("statistics", result_for, problem, theta, "fast", ok, 0.0)
    fit = [sum(t[k][j] for k in t if k.startswith("fit")) for j in range(args.records)]
    print(f"{'stage':>18} {'median ms':>9}   (CPU time, {args.records} records)")
    for k, v in t.items():
        print(f"{k:>18} {1e3 * np.median(v):9.2f}")
    print(f"{'fit total':>18} {1e3 * np.median(fit):9.2f}")
    print(f"model evaluations per fit (with statistics): median {int(np.median(evals))}")
    print(f"fits whose close basins went to more than one full-rate solve: {sum(k > 1 for k in n_basins)} of {len(n_basins)}")
    with tempfile.TemporaryDirectory() as d:
        csv = f"{d}/run.csv"
        subprocess.run([sys.executable, "-m", "pilotsim.cli", "simulate", "-o", csv], check=True, capture_output=True)
        walls = []
        for _ in range(5):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pilotsim.cli", "identify", csv], check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
    print(f"cold import of pilotsim.identify/simulate/sweep: {cold_import:.2f} s wall; "
          f"`pilotsim identify run.csv` as a process: best {min(walls):.2f} s, median {np.median(walls):.2f} s wall")


if __name__ == "__main__":
    main()
