"""Time one 90 s closed-loop run (pool2011, 100 Hz, remnant on) for each target condition.

Target (issue 2): under 20 ms per run on the project's 2-core machine.
Run: python benchmarks/bench_simulate.py
"""

from __future__ import annotations

import time

import numpy as np

from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.simulate import simulate

CONDITIONS = {
    "NO": ForcingSpec(name="zero"),
    "MS": ForcingSpec(name="multisine"),
    "R0.5": ForcingSpec(name="ramp", params={"rate": 0.5}),
    "R3.0": ForcingSpec(name="ramp", params={"rate": 3.0}),
    "Rinf": ForcingSpec(name="step"),
}


def main(repeats: int = 50) -> None:
    simulate(RunConfig())  # warm-up: imports, plugin discovery
    print(f"{'condition':>9}  {'median ms':>9}  {'min ms':>7}  runs")
    for name, spec in CONDITIONS.items():
        times = []
        for seed in range(repeats):
            cfg = RunConfig(target=spec, seed=seed)
            t0 = time.perf_counter()
            simulate(cfg)
            times.append(time.perf_counter() - t0)
        ms = 1e3 * np.array(times)
        print(f"{name:>9}  {np.median(ms):9.2f}  {ms.min():7.2f}  {repeats}")


if __name__ == "__main__":
    main()
