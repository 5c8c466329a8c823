"""The records of ``pilotsim track``: a parameter's trajectory, the recursive-ARX baseline's, and
the whole result."""

from __future__ import annotations

from typing import TYPE_CHECKING, Optional

from pydantic import BaseModel, ConfigDict

from pilotsim.records import FitResult

if TYPE_CHECKING:
    import pandas


class ParameterTrace(BaseModel):
    """One parameter over the tracker's time grid: estimate and standard deviation per block."""

    model_config = ConfigDict(extra="forbid")

    value: list[float]
    std: list[float]


class StepChange(BaseModel):
    """One parameter across a sudden change: the smoothed estimates of the blocks either side, with
    their standard deviations."""

    model_config = ConfigDict(extra="forbid")

    before: float
    after: float
    std_before: float
    std_after: float


class JumpRecord(BaseModel):
    """A sudden change the tracker found (:mod:`pilotsim.track.jumps`): the time ``t`` (s, the start
    of the block it enters), the parameters that changed there (``changes``), twice the
    log-likelihood the change gained (``lr``) and what the best single parameter gained alone
    (``single``, against the result's ``jump_threshold``)."""

    model_config = ConfigDict(extra="forbid")

    t: float
    changes: dict[str, StepChange]
    lr: float
    single: float


class ArxTrack(BaseModel):
    """The recursive-ARX baseline (:mod:`pilotsim.track.arx`): ``values`` of the pilot parameters it
    yields (NaN where its poles are not a complex pair) on the time grid ``t``; the ARX orders and
    delays (samples at ``fs``), the forgetting factor and its memory (s, chosen by the one-step
    prediction error)."""

    model_config = ConfigDict(extra="forbid")

    t: list[float]
    values: dict[str, list[Optional[float]]]
    fs: float
    orders: dict[str, int]
    delays: dict[str, int]
    forgetting: float
    memory: float
    prediction_error: float


class TrackResult(BaseModel):
    """A tracked run.

    - ``t``: the blocks' mid-times (s, the record's clock), ``block`` their length
    - ``warnings``: the start fit's, a start at its bounds, a trajectory leaving a parameter's bounds
    - ``smoothed``: per parameter, each block's estimate from the whole record and its standard
      deviation (the band is value +- 1.96 std); ``filtered``: from the data up to the block
    - ``process_noise``: each parameter's random-walk variance per second (maximum likelihood);
      ``walk_per_window``: the same as the standard deviation of the walk over the whole window in
      units of the time-invariant standard error (0.0001: constant; 1: it wanders by as much as the
      window can tell)
    - ``jumps``: the sudden changes found (a parameter's walk taking one large step), with the
      threshold twice their log-likelihood gain had to pass
    - ``band_factor``: the sandwich factor the standard deviations carry (module
      :mod:`pilotsim.track`); ``noise_order``, ``noise_variance``: the whitening AR model
    - ``loglik``: the log-likelihood at the chosen process noise; ``loglik_constant``: at the
      smallest (every parameter constant)
    - ``evaluations``: filter (and smoother) passes made; ``seconds``: the whole track, the start's fit
      and the baseline included
    - ``start``: the time-invariant fit the tracker starts from and is linearised at
    """

    model_config = ConfigDict(extra="forbid")

    file: str = ""
    model: str
    parameters: list[str]
    warnings: list[str] = []
    t: list[float]
    block: float
    smoothed: dict[str, ParameterTrace]
    filtered: dict[str, ParameterTrace]
    process_noise: dict[str, float]
    jumps: list[JumpRecord] = []
    jump_threshold: Optional[float] = None
    walk_per_window: dict[str, float]
    band_factor: dict[str, float]
    noise_order: int
    noise_variance: float
    loglik: float
    loglik_constant: float
    evaluations: int
    start: FitResult
    baseline: Optional[ArxTrack] = None
    seconds: float
    controlled_element: Optional[str] = None
    stick_gain: Optional[float] = None

    def to_dataframe(self, which: str = "smoothed") -> "pandas.DataFrame":
        """One row per block: t, then each parameter's value and std (``which``: smoothed or filtered)."""
        import pandas as pd

        if which not in ("smoothed", "filtered"):
            raise ValueError(f"which must be 'smoothed' or 'filtered', not {which!r}")
        traces = self.smoothed if which == "smoothed" else self.filtered
        data: dict[str, list[float]] = {"t": self.t}
        for name in self.parameters:
            data[name] = traces[name].value
            data[f"{name}_std"] = traces[name].std
        return pd.DataFrame(data)
