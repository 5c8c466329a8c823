"""One BLAS thread for a fit.

A fit's matrices are small (p x N with p about 7), and in a process whose BLAS starts a thread per
core (OpenBLAS by default) each of its thousands of small products pays the threads' hand-off: a
warm ``fast`` fit is about a fifth slower that way (measured with ``benchmarks/bench_identify.py``,
numbers in docs/scaling.md and CHANGELOG.md). Sweep workers are limited for
the whole process (``pilotsim.sweep.limit_threads``); a fit in the caller's own process is limited
for the fit only and the caller's setting is restored afterwards.
"""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def one_blas_thread():
    """Every loaded BLAS limited to one thread inside the block (``threadpoolctl``; it looks the
    libraries up on entry, about 0.3 ms, so one loaded after an earlier fit is limited too)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
