"""The notebook names of tracking work whatever was imported first (the report imports the
figure's module, which must not shadow ``ps.plot.track``)."""

import pilotsim.report.track  # noqa: F401  (imports the figure's module and pilotsim.track)
import pilotsim as ps
from pilotsim.records import RunConfig


def test_ps_track_and_its_figure_after_the_modules_are_imported():
    res = ps.track(ps.simulate(RunConfig(seed=2, remnant_ratio=0.05)), parameters=["K_pv"], baseline=False)
    fig = ps.plot.track(res)
    assert len(fig.axes) == 1 and res.parameters == ["K_pv"]
