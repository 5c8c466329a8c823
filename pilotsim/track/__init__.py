"""``pilotsim track``: each pilot parameter's trajectory over a run, with a confidence band, without
an assumed shape of the change.

The parameters are the state of a Kalman filter, each a random walk whose variance per second is
chosen by maximum likelihood (:mod:`pilotsim.track.kalman`); the pilot model's output is linearised
around the time-invariant fit of the same record, exactly in the gains and to first order in the
dynamics (:mod:`pilotsim.track.linearized`); the remnant's colour is taken out by an AR whitening
filter fitted to that fit's residual (:mod:`pilotsim.track.noise`). The filter runs over blocks
of ``BLOCK`` s, the Rauch-Tung-Striebel smoother gives every block's estimate from the whole
record. A parameter's walk may also take single large steps where the likelihood gain passes a
family-wise threshold (:mod:`pilotsim.track.jumps`), so a sudden change is not smeared over tens of
seconds. The bands are the smoother's (and the filter's) standard deviations times a per-parameter
sandwich factor of the whitened time-invariant fit (what colour the AR model leaves). A
recursive-ARX baseline (:mod:`pilotsim.track.arx`) runs on the same data for comparison.
"""

from pilotsim.facade import callable_module
from pilotsim.track.result import ArxTrack, JumpRecord, ParameterTrace, StepChange, TrackResult
from pilotsim.track.tracker import BLOCK, track

__all__ = ["BLOCK", "ArxTrack", "JumpRecord", "ParameterTrace", "StepChange", "TrackResult", "track"]

callable_module(__name__, track)
