"""Randomized multi-ramp target: ramps at ``rate`` deg/s to random levels, random holds, back to zero."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from pilotsim.errors import PilotsimError
from pilotsim.forcing import ForcingContext, ForcingFunctionBase
from pilotsim.forcing.base import ForcingParams

MAX_DRAWS = 10_000  # random draws allowed per level; see MultiRamp.breakpoints


class MultiRampParams(ForcingParams):
    n_levels: int = Field(6, ge=1, le=100, description="number of random levels visited")
    max_amplitude: float = Field(5.0, gt=0, le=1000, allow_inf_nan=False, description="deg; levels are uniform in [-max, max]")
    min_step: float = Field(1.0, ge=0, allow_inf_nan=False, description="deg; the smallest change between levels",
                            json_schema_extra={"bounds": "< max_amplitude"})
    rate: float = Field(3.0, gt=0, allow_inf_nan=False, description="deg/s")
    hold: tuple[float, float] = Field((2.0, 6.0), description="s; hold times are uniform in this range")
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _check(self):
        if not (0 <= self.hold[0] <= self.hold[1] < float("inf")):
            raise ValueError("hold must be (low, high) with 0 <= low <= high")
        # From level L a draw v ~ U(-A, A) is kept if |v - L| >= min_step. The first level starts from
        # L = 0, where that chance is 1 - min_step/A (the least over all L): zero unless min_step < A.
        if self.min_step >= self.max_amplitude:
            raise ValueError(f"min_step ({self.min_step:g}) must be smaller than max_amplitude "
                             f"({self.max_amplitude:g}): levels start from 0 and lie in [-max_amplitude, "
                             "max_amplitude]")
        return self


class MultiRamp(ForcingFunctionBase):
    name: ClassVar[str] = "multiramp"
    Params: ClassVar[type] = MultiRampParams

    def breakpoints(self, context: ForcingContext) -> tuple[np.ndarray, np.ndarray]:
        """Times (s) and levels (rad) of the piecewise-linear signal, starting and ending at zero.

        Each level is drawn uniformly in [-max_amplitude, max_amplitude] until it lies at least
        ``min_step`` from the previous one; a draw is kept with chance at least
        q = 1 - min_step/max_amplitude, so ``MAX_DRAWS`` draws fail with chance at most (1 - q)^MAX_DRAWS
        (below 5e-5 for q >= 0.001); then a one-line error instead of a search without end."""
        p = self.params
        rng = np.random.default_rng(p.seed)
        levels = [0.0]
        while len(levels) <= p.n_levels:
            for _ in range(MAX_DRAWS):
                v = rng.uniform(-p.max_amplitude, p.max_amplitude)
                if abs(v - levels[-1]) >= p.min_step:
                    levels.append(v)
                    break
            else:
                raise PilotsimError(
                    f"multiramp: no level at least min_step ({p.min_step:g} deg) from {levels[-1]:.3g} deg in "
                    f"{MAX_DRAWS} draws within max_amplitude ({p.max_amplitude:g} deg); use a smaller min_step")
        levels.append(0.0)
        t = context.window_start + rng.uniform(*p.hold)
        times, values = [t], [0.0]
        for level in levels[1:]:
            t += abs(level - values[-1]) / p.rate
            times.append(t)
            values.append(level)
            t += rng.uniform(*p.hold)
            times.append(t)
            values.append(level)
        times, values = times[:-1], values[:-1]
        if times[-1] > context.duration:
            raise PilotsimError(f"multiramp: {p.n_levels} levels need {times[-1]:.1f} s, more than the run's "
                                f"{context.duration:g} s; use fewer levels, shorter holds or a higher rate")
        return np.asarray(times), np.deg2rad(values)

    def signal(self, t: np.ndarray, context: ForcingContext) -> np.ndarray:
        times, values = self.breakpoints(context)
        return np.interp(np.asarray(t, float), times, values, left=0.0, right=0.0)

    def fourier(self, omega: np.ndarray, context: ForcingContext) -> np.ndarray:
        """Sum of ramps: each change dv over T seconds from t0 is (dv/T)(1 - e^{-sT})/s^2 e^{-s t0}."""
        times, values = self.breakpoints(context)
        w = np.asarray(omega, float)
        s = 1j * np.where(w == 0, 1.0, w)
        out = np.zeros(w.shape, complex)
        for t0, t1, v0, v1 in zip(times[:-1], times[1:], values[:-1], values[1:]):
            if v1 != v0:
                T = t1 - t0
                out += (v1 - v0) / T * (1 - np.exp(-s * T)) / s**2 * np.exp(-s * t0)
        area = float(np.sum((times[1:] - times[:-1]) * (values[1:] + values[:-1]) / 2))
        return np.where(w == 0, area, out)


__all__ = ["MultiRamp", "MultiRampParams"]
