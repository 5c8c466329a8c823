"""``track`` and ``pilotsim track``: the linearised model against the model itself, a low-noise
step followed, the truth kept apart, the outputs, and one-line errors."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pilotsim.cli import cli
from pilotsim.effects import build_model
from pilotsim.errors import PilotsimError
from pilotsim.identify import Problem
from pilotsim.io import write_record
from pilotsim.models import PilotModel
from pilotsim.records import RunConfig
from pilotsim.simulate import simulate
from pilotsim.track import TrackResult, track
from pilotsim.track.linearized import basis
from tests.helpers import assert_one_error

STEP = {"K_pv": {"kind": "step", "before": 1.2, "after": 1.8, "time": 50.0}}


@pytest.fixture(scope="module")
def record():
    return simulate(RunConfig(seed=3))


def test_basis_is_exact_in_the_gains_and_first_order_in_the_dynamics(record):
    pm = build_model("pool2011")
    problem = Problem(record, pm)
    theta = pm.vector(record.metadata["parameters"])
    B = basis(problem, theta, pm.names)
    np.testing.assert_allclose(B.predict(theta), problem.predict(theta), rtol=0, atol=1e-12)
    moved = theta.copy()
    moved[pm.index["K_pv"]] *= 1.5
    moved[pm.index["K_pm"]] *= 0.6  # gains enter exactly, however far they move
    np.testing.assert_allclose(B.predict(moved), problem.predict(moved), rtol=0, atol=1e-12)
    errors = []
    for h in (2e-3, 1e-3):  # a delay: the error of the first-order model is second order (quarters as h halves)
        d = theta.copy()
        d[pm.index["tau_v"]] += h
        errors.append(np.max(np.abs(B.predict(d) - problem.predict(d))))
    assert errors[1] == pytest.approx(errors[0] / 4, rel=0.05)


def test_a_low_noise_step_is_followed_within_4_s():
    # 0.1 % remnant: the noise floor of 4 s of data is ~2 % of the gain; the tracker must get within 10 % of the
    # new value by 4 s after the step and stay within the band of the old value before it (known truth)
    rec = simulate(RunConfig(seed=5, remnant_ratio=0.001, schedule=STEP))
    res = track(rec, parameters=["K_pv", "K_pm"], baseline=False)
    t, v = np.asarray(res.t), np.asarray(res.smoothed["K_pv"].value)
    assert abs(np.interp(54.0, t, v) - 1.8) <= 0.18
    assert np.all(np.abs(v[t < 46] - 1.2) <= 0.12)
    assert np.all(np.abs(v[t > 54] - 1.8) <= 0.18)
    # the step is found as a jump of K_pv in the block it falls in (0.2 s blocks), and nothing else jumps
    assert len(res.jumps) == 1 and list(res.jumps[0].changes) == ["K_pv"] and abs(res.jumps[0].t - 50.0) <= 0.4
    assert res.jumps[0].single > res.jump_threshold
    change = res.jumps[0].changes["K_pv"]
    assert abs(change.before - 1.2) <= 0.12 and abs(change.after - 1.8) <= 0.18


def test_no_jump_where_nothing_changes(record):
    # a constant pilot: no sudden change passes the family-wise threshold here (the rate over 100 records is
    # measured by benchmarks/validate_track.py); with jumps off the result is the Gaussian walk's
    res = track(record, baseline=False)
    assert res.jumps == [] and res.jump_threshold > 10
    assert track(record, baseline=False, max_jumps=0).smoothed == res.smoothed


def test_truth_is_not_read(record):
    # the same result with everything simulate knows removed from the metadata
    bare = record.model_copy(update={"metadata": {k: v for k, v in record.metadata.items()
                                                  if k not in ("parameters", "schedule", "remnant_gain",
                                                               "remnant_ratio", "seed")}})
    a = track(record, parameters=["K_pv", "T_L"], baseline=False)
    b = track(bare, parameters=["K_pv", "T_L"], baseline=False)
    assert a.smoothed == b.smoothed and a.process_noise == b.process_noise


def test_result_is_a_record_with_a_baseline(record):
    res = track(record)
    assert TrackResult.model_validate_json(res.model_dump_json()) == res
    assert set(res.parameters) == set(build_model("pool2011").names)
    assert len(res.t) == len(res.smoothed["K_pv"].value) == len(res.filtered["K_pv"].std)
    assert res.baseline is not None and {"K_pv", "omega_nm", "zeta_nm"} <= set(res.baseline.values)
    frame = res.to_dataframe()
    assert list(frame.columns[:3]) == ["t", "K_pv", "K_pv_std"] and len(frame) == len(res.t)


def test_bad_input_is_one_line(record):
    with pytest.raises(PilotsimError, match="no parameter 'K_x'"):
        track(record, parameters=["K_x"])
    with pytest.raises(PilotsimError, match="needs a linear model"):
        track(record, "pool2011+gain_drift")
    with pytest.raises(PilotsimError, match="no parameters to track"):
        track(record, PilotModel("empty", "no parameters", (), (), nm=None))
    with pytest.raises(PilotsimError, match="too short to track"):
        track(record, block=20.0)


def test_cli_writes_the_report_and_json(tmp_path, record):
    data = tmp_path / "run.csv"
    write_record(record, data)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["track", str(data), "--parameters", "K_pv,K_pm", "--no-baseline", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "index.html").exists() and (out / "figures" / "track.png").exists()
    res = TrackResult.model_validate(json.loads((out / "track.json").read_text()))
    assert res.parameters == ["K_pv", "K_pm"] and res.baseline is None
    result = CliRunner().invoke(cli, ["track", str(data), "--parameters", "K_pv", "--no-baseline", "--json"])
    assert json.loads(result.output)["parameters"] == ["K_pv"]


def test_cli_errors_write_nothing(tmp_path, record):
    data = tmp_path / "run.csv"
    write_record(record, data)
    out = tmp_path / "out"
    assert_one_error(CliRunner().invoke(cli, ["track", str(data), "--parameters", "nope", "-o", str(out)]),
                     "no parameter 'nope'")
    assert not out.exists()
    assert_one_error(CliRunner().invoke(cli, ["track", str(data), "--model", "pool2011+control_saturation"]),
                     "needs a linear model")
    assert_one_error(CliRunner().invoke(cli, ["track", str(tmp_path / "missing.csv")]), "missing.csv")
