"""Per condition and parameter: mean, bias and spread (% of the true value) and the Lilliefors test.

- bias_pct = 100 (mean - true) / true
- std_pct = 100 std / |true| (sample standard deviation, ddof = 1)
- Lilliefors (statsmodels): D, the largest distance between the empirical distribution and a normal
  one with the sample's mean and standard deviation, and its p-value; ``normal`` is p >= alpha.
  The p-value comes from a table that ends at 0.001: a p at that floor means p <= 0.001.
  ``lilliefors_p`` stays a number (0.001 there) and ``lilliefors_p_bound`` is True where it is only
  an upper bound, so that CSV and JSON hold numbers; the terminal and HTML show ``<= 0.001``
  (``p_text``).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Iterable, Mapping

import numpy as np

ALPHA = 0.05
MIN_FOR_TEST = 5
P_FLOOR = 0.001  # smallest p-value statsmodels' Lilliefors table gives; smaller ones are clipped to it


def at_floor(p: float | None) -> bool:
    """Whether the p-value is the table's floor, so only an upper bound of the true p."""
    return p is not None and p <= P_FLOOR * (1 + 1e-9)


def p_text(p: float | None) -> str | float | None:
    """The p-value as a table shows it (terminal, HTML): ``"<= 0.001"`` at the table's floor, else the
    number. Files hold the number and ``lilliefors_p_bound`` instead."""
    return f"<= {P_FLOOR:g}" if at_floor(p) else p


def lilliefors(values: np.ndarray) -> tuple[float | None, float | None]:
    """(D, p) or (None, None) when there are too few values or no spread to test."""
    x = np.asarray(values, float)
    if x.size < MIN_FOR_TEST or np.ptp(x) == 0:
        return None, None
    from statsmodels.stats.diagnostic import lilliefors as _lf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # p-values beyond the table's range are clipped, with a warning
        d, p = _lf(x, dist="norm", pvalmethod="table")
    return float(d), float(p)


def parameter_summary(values: np.ndarray, true: float) -> dict[str, Any]:
    x = np.asarray(values, float)
    mean = float(np.mean(x))
    std = float(np.std(x, ddof=1)) if x.size > 1 else float("nan")
    d, p = lilliefors(x)
    bound = None if p is None else at_floor(p)
    if bound:
        p = P_FLOOR  # the table's floor as it is written, not statsmodels' 0.000999...
    scale = abs(true) if true != 0 else float("nan")
    return {"mean": mean, "bias_pct": 100 * (mean - true) / scale if true != 0 else None,
            "std_pct": 100 * std / scale if true != 0 and math.isfinite(std) else None,
            "std": std if math.isfinite(std) else None,
            "lilliefors_D": d, "lilliefors_p": p,
            "lilliefors_p_bound": bound, "normal": None if p is None else bool(p >= ALPHA),
            "n": int(x.size), "true": true}


def summarize(rows: Iterable[Mapping[str, Any]], truth: Mapping[str, float],
              order: list[str] | None = None) -> dict[str, Any]:
    """{'conditions': {condition: {parameter: summary}}} from store rows."""
    by_cond: dict[str, dict[str, list[float]]] = {}
    for row in rows:
        cond = by_cond.setdefault(row["condition"], {})
        for k, v in row["estimates"].items():
            cond.setdefault(k, []).append(v)
    names = order or sorted(by_cond)
    names = [c for c in names if c in by_cond] + [c for c in sorted(by_cond) if c not in names]
    return {"conditions": {c: {k: parameter_summary(np.array(v), truth[k]) for k, v in by_cond[c].items()}
                           for c in names}}
