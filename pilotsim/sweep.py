"""Monte-Carlo sweeps: target conditions x remnant realizations, each simulated and identified.

Conditions are ``NO`` (zero target), ``MS`` (multisine target) and one ramp condition per rate
(``R0.5``, ``R1.0``, ``R3.0``, ``R10.0``, ``Rinf``); the multisine disturbance is present in all.
Realization r uses the same remnant noise in every condition (common random numbers, which sharpen
comparisons between conditions); its noise and estimator seeds come from
``numpy.random.SeedSequence(seed, spawn_key=(r,))`` alone, so results are bit-identical for any
number of workers and any engine (local processes or a Dask cluster).
"""

from __future__ import annotations

import math
import os
import signal
from contextlib import contextmanager, nullcontext
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pilotsim import __version__
from pilotsim.errors import PilotsimError
from pilotsim.records import ForcingSpec, RunConfig
from pilotsim.store import Store

PAPER_RAMPS = (0.5, 1.0, 3.0, 10.0, math.inf)


def condition_name(rate: float) -> str:
    if math.isinf(rate):
        return "Rinf"
    text = f"{rate:.1f}"
    return f"R{text}" if float(text) == rate else f"R{rate:g}"


def parse_ramps(text: str) -> list[float]:
    """'0.5,1,3,10,inf' -> rates in deg/s; each must be a positive number or inf."""
    rates = []
    for item in str(text).split(","):
        item = item.strip()
        try:
            rate = float(item)
        except ValueError:
            raise PilotsimError(f"--ramps: {item!r} is not a number (give rates in deg/s, e.g. 0.5,1,3,10,inf)") from None
        if not rate > 0:
            raise PilotsimError(f"--ramps: rate {item} must be positive (inf for steps)")
        rates.append(rate)
    if not rates:
        raise PilotsimError("--ramps: give at least one rate")
    return rates


def parse_condition(name: str) -> tuple[str, ForcingSpec, float | None]:
    """A condition name -> (canonical name, target spec, ramp rate or None)."""
    n = name.strip()
    if n.upper() == "NO":
        return "NO", ForcingSpec(name="zero"), None
    if n.upper() == "MS":
        return "MS", ForcingSpec(name="multisine", params={"table": "target"}), None
    if n[:1] in "Rr" and len(n) > 1:
        try:
            rate = float(n[1:])
        except ValueError:
            rate = None
        if rate is not None and rate > 0:
            return condition_name(rate), ForcingSpec(name="ramp", params={"rate": rate}), rate
    raise PilotsimError(f"unknown condition {name!r} (use NO, MS or R<rate in deg/s>, e.g. R3.0 or Rinf)")


class SweepConfig(BaseModel):
    """A sweep: which conditions, how many realizations, how each run is simulated and identified."""

    model_config = ConfigDict(extra="forbid")

    ramps: list[float] = Field(default_factory=lambda: list(PAPER_RAMPS))
    conditions: list[str] | None = None
    realizations: int = Field(100, ge=1, le=1_000_000)
    estimator: Literal["fast", "paper"] = "fast"
    seed: int = Field(0, ge=0)
    run: RunConfig = Field(default_factory=RunConfig, description="base run; its target is set per condition")
    ramp_params: dict[str, Any] = Field(default_factory=dict, description="extra ramp parameters (amplitude, starts)")

    @field_validator("ramps")
    @classmethod
    def _rates(cls, v):
        if not v or any(not (r > 0) for r in v):
            raise ValueError("ramp rates must be positive (inf for steps)")
        return v

    def condition_specs(self) -> dict[str, ForcingSpec]:
        names = self.conditions if self.conditions else ["NO", "MS"] + [condition_name(r) for r in self.ramps]
        out: dict[str, ForcingSpec] = {}
        for n in names:
            canon, spec, rate = parse_condition(n)
            if rate is not None:
                spec = ForcingSpec(name="ramp", params={**self.ramp_params, "rate": rate})
            out[canon] = spec
        return out

    def identity(self) -> dict[str, Any]:
        """What must match for a store to be resumed (realizations and conditions may grow)."""
        d = self.model_dump(mode="json", exclude={"realizations", "conditions", "ramps"})
        d["pilotsim"] = __version__.split(".")[0]
        return d


@dataclass(frozen=True)
class Task:
    condition: str
    target: ForcingSpec
    realization: int


def seeds_for(sweep_seed: int, realization: int) -> tuple[int, int]:
    """(remnant noise seed, estimator seed) of one realization, from the sweep seed alone."""
    state = np.random.SeedSequence(sweep_seed, spawn_key=(realization,)).generate_state(2)
    return int(state[0]), int(state[1])


def run_task(config: SweepConfig, task: Task) -> dict[str, Any]:
    """Simulate and identify one (condition, realization); a row for the store."""
    from pilotsim.identify import identify
    from pilotsim.simulate import simulate

    noise_seed, est_seed = seeds_for(config.seed, task.realization)
    run = config.run.model_copy(update={"target": task.target, "seed": noise_seed})
    record = simulate(run)
    fit = identify(record, run.model, config.estimator, seed=est_seed)
    return {"condition": task.condition, "realization": task.realization, "seed": noise_seed,
            "estimates": fit.estimates, "std_errors": fit.std_errors, "std_errors_robust": fit.std_errors_robust,
            "cost": fit.cost, "vaf": fit.vaf, "converged": fit.converged, "within_bounds": fit.within_bounds,
            "n_evaluations": fit.n_evaluations, "seconds": fit.seconds}


class SweepInterrupted(PilotsimError):
    def __init__(self, done: int, total: int, store: Path) -> None:
        super().__init__(f"interrupted: {done} of {total} identifications are in {store}; "
                         "run the same command again to resume")
        self.done, self.total = done, total


@dataclass
class SweepSummary:
    store: Path
    total: int
    already_done: int
    ran: int


Progress = Callable[[int, int], None]


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
_limited_pid: int | None = None


def limit_threads() -> None:
    """One thread for every BLAS/OpenMP pool in this process (a sweep's parallelism is its workers:
    each task is small, and a BLAS that starts a thread per core in every worker oversubscribes the
    cores). Done in the worker itself, once per process, so the user's environment does not matter;
    libraries loaded later get the environment variables."""
    global _limited_pid
    if _limited_pid == os.getpid():
        return
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    import scipy.fft  # noqa: F401  the libraries a task uses, loaded before their pools are limited
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    _limited_pid = os.getpid()


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    limit_threads()


def run_task_limited(config: SweepConfig, task: Task) -> dict[str, Any]:
    """``run_task`` with the process's thread pools limited to one thread (the Dask task)."""
    limit_threads()
    return run_task(config, task)


def _run_local(config, tasks, workers, on_row):
    if workers <= 1:
        from threadpoolctl import threadpool_limits

        import scipy.fft  # noqa: F401
        import scipy.linalg  # noqa: F401

        with threadpool_limits(limits=1):  # as in a worker process; restored afterwards
            for task in tasks:
                on_row(run_task(config, task))
        return
    in_flight = set()
    pending = iter(tasks)
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
        try:
            while True:
                while len(in_flight) < 4 * workers:
                    task = next(pending, None)
                    if task is None:
                        break
                    in_flight.add(pool.submit(run_task, config, task))
                if not in_flight:
                    break
                finished, in_flight = wait(in_flight, return_when=FIRST_COMPLETED)
                for f in finished:
                    on_row(f.result())
        except BaseException:
            for f in in_flight:
                f.cancel()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def connect_dask(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise PilotsimError("--scheduler needs Dask distributed: pip install 'pilotsim[dask]'") from None
    try:
        return Client(address, timeout="5s")
    except (OSError, TimeoutError) as exc:
        raise PilotsimError(f"cannot reach the Dask scheduler at {address}: {exc}".splitlines()[0]) from None
    except ValueError as exc:
        raise PilotsimError(f"bad scheduler address {address!r}: {exc}") from None


class ClusterLost(PilotsimError):
    """The Dask scheduler went away (or tasks kept killing workers) in the middle of a sweep."""


def _address(client) -> str:
    try:
        return str(client.scheduler.address)
    except AttributeError:
        return "?"


def _run_dask(config, tasks, client, on_row):
    """Tasks to the cluster, rows back as they finish. A worker that dies loses nothing: the
    scheduler runs its tasks again elsewhere (each task is a pure function of its seed, so the
    numbers do not depend on where it ran). Losing the scheduler ends the sweep with ClusterLost."""
    from concurrent.futures import CancelledError

    from distributed import as_completed
    from distributed.comm import CommClosedError
    from distributed.scheduler import KilledWorker

    futures = client.map(run_task_limited, [config] * len(tasks), tasks, pure=False)
    try:
        for future in as_completed(futures):
            on_row(future.result())
    except KilledWorker as exc:
        client.cancel(futures)
        raise ClusterLost(f"Dask workers kept dying while running {exc.task}; "
                          "fix the workers (memory, crashes) and run the same command again to resume") from None
    except (CancelledError, CommClosedError) as exc:
        reason = getattr(exc, "reason", None) or type(exc).__name__
        raise ClusterLost(f"lost the Dask scheduler at {_address(client)} ({reason})") from None
    except BaseException:
        client.cancel(futures)
        raise


@contextmanager
def _quiet_client():
    """The Dask client logs tracebacks while it tries to reconnect to a lost scheduler (also when
    it closes); the sweep says in one line what happened, so those are silenced meanwhile."""
    import logging

    try:
        import distributed  # noqa: F401  (its import sets these loggers' levels: first import, then quieten)
    except ImportError:
        pass
    quiet = [logging.getLogger(n) for n in ("distributed.client", "distributed.comm", "distributed.core",
                                             "distributed.batched", "distributed.utils")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(quiet, levels):
            lg.setLevel(level)


def run_sweep(config: SweepConfig, store_path: str | Path = "pilotsim-results.sqlite", workers: int | None = None,
              scheduler: str | None = None, client=None, new: bool = False,
              progress: Progress | None = None) -> SweepSummary:
    """Run (or resume) a sweep into an SQLite store; every finished row is committed at once."""
    specs = config.condition_specs()
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise PilotsimError("--workers must be at least 1")
    own_client = None
    with _quiet_client() if (scheduler is not None or client is not None) else nullcontext():
        if scheduler is not None and client is None:
            own_client = client = connect_dask(scheduler)
        return _sweep_into_store(config, specs, store_path, workers, scheduler, client, own_client, new, progress)


def _sweep_into_store(config, specs, store_path, workers, scheduler, client, own_client, new, progress):
    try:
        store = Store.for_sweep(store_path, config.model_dump(mode="json"), config.identity(), new=new)
        with store:
            done = store.done()
            tasks = [Task(name, spec, r) for name, spec in specs.items() for r in range(config.realizations)
                     if (name, r) not in done]
            total = len(specs) * config.realizations
            already = total - len(tasks)
            count = already
            if progress:
                progress(count, total)

            def on_row(row):
                nonlocal count
                store.add(row)
                count += 1
                if progress:
                    progress(count, total)

            try:
                if client is not None:
                    _run_dask(config, tasks, client, on_row)
                else:
                    _run_local(config, tasks, workers, on_row)
            except KeyboardInterrupt:
                raise SweepInterrupted(count, total, store.path) from None
            except ClusterLost as exc:
                raise ClusterLost(f"{exc}: {count} of {total} identifications "
                                  f"are committed in {store.path}; start a scheduler and workers and run "
                                  "the same command again to resume") from None
            return SweepSummary(store.path, total, already, len(tasks))
    finally:
        if own_client is not None:
            own_client.close()
