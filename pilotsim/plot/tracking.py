"""The figure of ``pilotsim track``: each tracked parameter over the run, the smoothed estimate with
its 95 % band, the filtered estimate, the time-invariant fit and, where computed, the recursive-ARX
baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from pilotsim.plot.base import axes_grid
from pilotsim.track.result import TrackResult


def trajectories(result: TrackResult, ax: Any = None, truth: dict[str, Any] | None = None) -> Any:
    """One panel per parameter. ``truth``: optional known trajectories (name -> (t, values)) of a
    simulated run, drawn for a person to compare (the tracker never sees them)."""
    n = len(result.parameters)
    fig, axes = axes_grid(ax, n, 1, (8.0, 1.9 * n + 0.6), sharex=True)
    t = np.asarray(result.t)
    for a, name in zip(axes[:, 0], result.parameters):
        s, f = result.smoothed[name], result.filtered[name]
        v, sd = np.asarray(s.value), np.asarray(s.std)
        a.fill_between(t, v - 1.96 * sd, v + 1.96 * sd, color="C0", alpha=0.25, lw=0, label="smoothed, 95 % band")
        a.plot(t, v, color="C0", lw=1.4)
        a.plot(t, f.value, color="C1", lw=0.8, ls="--", label="filtered")
        a.axhline(result.start.estimates[name], color="0.4", lw=0.8, ls=":", label="time-invariant fit")
        lows, highs = [np.nanmin(v - 4 * sd), np.nanpercentile(f.value, 2)], [np.nanmax(v + 4 * sd),
                                                                           np.nanpercentile(f.value, 98)]
        if result.baseline is not None and name in result.baseline.values:
            vals = np.array([np.nan if x is None else x for x in result.baseline.values[name]], float)
            a.plot(result.baseline.t, vals, color="C2", lw=0.7, alpha=0.8, label="recursive ARX")
            if np.any(np.isfinite(vals)):
                lows.append(np.nanpercentile(vals, 10))
                highs.append(np.nanpercentile(vals, 90))
        lo, hi = min(lows), max(highs)  # the filter's first seconds and the baseline's widest excursions clipped
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
            a.set_ylim(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
        if truth and name in truth:
            tt, tv = truth[name]
            a.plot(tt, tv, color="k", lw=1.0, label="truth (simulation)")
        for jump in result.jumps:
            if name in jump.changes:
                a.axvline(jump.t, color="C3", lw=0.8, ls="-.", label="sudden change")
        unit = result.start.units.get(name, "")
        a.set_ylabel(f"{name}" + (f", {unit}" if unit and unit != "-" else ""))
        a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1, 0].set_xlabel("t, s")
    return fig
