"""diagnose: effects as plugins, the non-LTI simulator, and a quick subset of the validation in
benchmarks/validate_diagnose.py (the full rates are measured there)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import shared_data
from pilotsim.cli import cli
from pilotsim.diagnose import diagnose
from pilotsim.effects import EffectContext, discover, extend_model, get_effect
from pilotsim.errors import PilotsimError
from pilotsim.forcing import create
from pilotsim.models import get_model
from pilotsim.nonlinear import OVERSAMPLE, simulate_blocks
from pilotsim.plant import parse_controlled_element
from pilotsim.records import DataRecord, ForcingSpec, RunConfig
from pilotsim.simulate import forcing_context, simulate
from conftest import assert_one_error

R3 = ForcingSpec(name="ramp", params={"rate": 3.0})
BUILTIN = {"target_feedforward", "motion_feedback", "visual_lead", "visual_lag", "gain_drift", "control_saturation"}


def test_builtin_effects_come_through_entry_points():
    plugins, problems = discover()
    assert BUILTIN <= set(plugins) and all(plugins[n].distribution == "pilotsim" for n in BUILTIN)
    result = CliRunner().invoke(cli, ["plugins", "--json"])
    listed = {p["name"] for p in json.loads(result.output)["plugins"]["pilotsim.effects"]}
    assert BUILTIN <= listed


def test_neutral_effects_leave_the_model_unchanged():
    ctx = EffectContext()
    omega = np.linspace(0.1, 30, 50)
    for name, base in (("target_feedforward", "pool2011"), ("motion_feedback", "visual-lead"),
                       ("visual_lead", "visual-gain"), ("visual_lag", "visual-lead")):
        m = get_model(base)
        ext = extend_model(m, [name], ctx)
        theta = ext.vector(get_effect(name).neutral(ctx))
        r0, r1 = m.response(omega, m.nominal), ext.response(omega, theta)
        for k in r0:
            np.testing.assert_allclose(r1[k], r0[k], rtol=1e-12, err_msg=name)
        assert np.all(np.abs(r1.get("ft", np.zeros(1))) == 0)


def test_block_simulator_agrees_with_the_frequency_domain_one():
    """The non-LTI simulator, run on an LTI model, against the exact one: better than 0.5 % RMS
    (measured 0.13-0.33 %: bilinear discretization at 1 kHz and delays rounded to 1 ms)."""
    cfg = RunConfig(target=R3, seed=3)
    rec = simulate(cfg)
    m, ce = get_model("pool2011"), parse_controlled_element("4/s^2")
    ctx = forcing_context(cfg, ce)
    tf = np.arange(rec.n * OVERSAMPLE) / (cfg.fs * OVERSAMPLE)
    out = simulate_blocks(m, m.nominal, ce, cfg.stick_gain, create("ramp", {"rate": 3.0}).signal(tf, ctx),
                          create("multisine", {"table": "disturbance"}).signal(tf, ctx),
                          np.interp(tf, rec.t, rec.extra["n"]), cfg.fs, 8192)
    for k in ("x", "e", "u"):
        ref = getattr(rec, k)
        rel = np.sqrt(np.mean((out[k] - ref) ** 2)) / np.sqrt(np.mean(ref**2))
        assert rel < 0.005, f"{k}: {100 * rel:.3f} %"


def test_saturation_and_drift_are_simulated():
    sat = simulate(RunConfig(effects=["control_saturation"], seed=2))
    limit = sat.metadata["parameters"]["u_max"]
    assert np.max(np.abs(sat.u)) <= limit + 1e-12 and np.mean(np.abs(sat.u) >= limit * 0.999) > 0.005
    drift = simulate(RunConfig(effects=["gain_drift"], params={"K_drift": 0.8}, seed=2))
    plain = simulate(RunConfig(seed=2))
    first, last = slice(900, 3000), slice(7000, 9000)
    ratio = np.std(drift.u[last]) / np.std(drift.u[first]) / (np.std(plain.u[last]) / np.std(plain.u[first]))
    assert ratio > 1.1  # the gain grows over the run, so does the control activity


@pytest.mark.parametrize("name, cfg, base", [
    ("target_feedforward", RunConfig(seed=11, target=R3, effects=["target_feedforward"]), "pool2011"),
    ("control_saturation", RunConfig(seed=12, effects=["control_saturation"]), "pool2011"),
    ("visual_lead", RunConfig(seed=13, model="visual-lead"), "visual-gain"),
    ("gain_drift", RunConfig(seed=15, effects=["gain_drift"], params={"K_drift": 0.8}), "pool2011"),
    ("motion_feedback", RunConfig(seed=16, target=R3, model="pool2011"), "visual-lead"),
])
def test_a_hidden_effect_is_named_first(name, cfg, base):
    d = diagnose(simulate(cfg), base, max_steps=1)
    assert d.named_effects[:1] == [name], d.steps[0].candidates
    before, after = d.steps[0], d.steps[-1]
    assert after.cost < before.cost and after.bic < before.bic


def test_clean_data_name_nothing():
    d = diagnose(simulate(RunConfig(seed=14, target=R3, display="pursuit")), "pool2011")
    assert d.named_effects == [] and d.final_model == "pool2011"
    assert {c.effect for c in d.steps[0].candidates} == {"target_feedforward", "visual_lag", "gain_drift",
                                                         "control_saturation"}


def test_bad_input():
    rec = simulate(RunConfig(seed=1, duration=30, measurement_window=25))
    with pytest.raises(PilotsimError, match="unknown effect 'nope'"):
        diagnose(rec, "pool2011", ["nope"])
    with pytest.raises(PilotsimError, match="alpha"):
        diagnose(rec, "pool2011", alpha=1.5)
    t = np.arange(3000) / 100
    no_ft = DataRecord(t=t, e=np.sin(t), x=np.cos(t), u=np.sin(2 * t))
    with pytest.raises(PilotsimError, match="needs signal\\(s\\) ft"):
        diagnose(no_ft, "pool2011", ["target_feedforward"])
    with pytest.raises(PilotsimError, match="cannot extend model"):
        diagnose(rec, "pool2011", ["motion_feedback"])


def test_cli_diagnose_json_and_report(tmp_path):
    runner = CliRunner()
    data = tmp_path / "ff.csv"
    r = runner.invoke(cli, ["simulate", "--target", "ramp", "--effect", "target_feedforward", "--effect-param",
                            "K_ff=0.8", "--seed", "5", "-o", str(data)])
    assert r.exit_code == 0, r.output
    assert json.loads(json.dumps(__import__("pilotsim.io", fromlist=["x"]).read_record(data).metadata["effects"])) \
        == ["target_feedforward"]
    r = runner.invoke(cli, ["diagnose", str(data), "--json", "--max-steps", "1", "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert {"file", "base_model", "final_model", "named_effects", "steps"} <= set(d)
    assert d["named_effects"] == ["target_feedforward"]
    step = d["steps"][0]
    assert {"model", "added_effect", "vaf", "cost", "bic", "discrepancy", "candidates"} <= set(step)
    assert {"effect", "statistic", "p_value"} <= set(step["candidates"][0])
    assert step["family_p"] < 0.01 and all("bic_gain" in c for c in step["candidates"])  # all refitted
    # the correlation of the residual with the target's derivative shrinks once feedforward is in
    c0 = d["steps"][0]["discrepancy"]["correlation"]["dft/dt"]["max_abs"]
    c1 = d["steps"][1]["discrepancy"]["correlation"]["dft/dt"]["max_abs"]
    assert c1 < c0
    html = (tmp_path / "rep" / "index.html").read_text()
    assert html.count("data:image/png;base64,") == 3


@pytest.mark.parametrize("args, message", [
    (["--effects", "nope"], "unknown effect 'nope'"),
    (["--alpha", "0"], "--alpha must be between 0 and 1"),
    (["--alpha", "1.2"], "--alpha must be between 0 and 1"),
    (["--model", "nope"], "unknown model"),
])
def test_cli_diagnose_bad_input(tmp_path, args, message):
    data = tmp_path / "r.csv"
    assert CliRunner().invoke(cli, ["simulate", "--duration", "20", "--measurement-window", "15",
                                    "-o", str(data)]).exit_code == 0
    r = CliRunner().invoke(cli, ["diagnose", str(data), *args])
    assert_one_error(r, message)


def test_cli_effect_param_needs_effect(tmp_path):
    r = CliRunner().invoke(cli, ["simulate", "--effect-param", "K_ff=1", "-o", str(tmp_path / "x.csv")])
    assert r.exit_code == 2 and "--effect-param needs an --effect" in r.output


def test_cphs2017_feedforward_is_found():
    """Real pursuit data (Yamagami et al.): a feedback-only model misses the feedforward."""
    from pilotsim.io import read_record

    path = shared_data("cphs2017/dp_20170901-100550_su17v3_fo_r-sos+E_d-sos+O_s49_p0a6_+1.csv")
    d = diagnose(read_record(path), "visual-lead", max_steps=1)
    assert d.named_effects == ["target_feedforward"]
    assert d.steps[1].vaf > d.steps[0].vaf + 10  # measured 59.0 -> 80.2 %
