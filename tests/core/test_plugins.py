"""The one plugin loader (pilotsim.plugins): clashes with built-ins, broken imports, plugins that fail
when used, and what `pilotsim plugins` reports. The fake plugins are a real distribution: a
temporary ``*.dist-info`` with entry points on sys.path, found by importlib.metadata like any other."""

import json
import re
import sys
import textwrap

import numpy as np
import pytest
from click.testing import CliRunner

from tests.helpers import ROOT, assert_one_error
from pilotsim.cli import cli
from pilotsim.effects import EFFECTS, EffectContext, get_effect, safe_extend
from pilotsim.errors import PilotsimError
from pilotsim.forcing import create
from pilotsim.forcing.registry import FORCING
from pilotsim.models import get_model
from pilotsim.plugins import PluginFailure
from pilotsim.version import __version__
from pilotsim.records import RunConfig
from pilotsim.simulate import simulate

FAKE_MODULE = '''
import numpy as np
from pilotsim.forcing import ForcingFunctionBase
from pilotsim.effects import VisualLead


class FakeRamp(ForcingFunctionBase):
    name = "ramp"

    def signal(self, t, context):
        raise AssertionError("the clashing plugin must never be used")


class Explodes(ForcingFunctionBase):
    name = "explodes"

    def signal(self, t, context):
        raise ZeroDivisionError("a plugin bug")


class FakeLead(VisualLead):
    def extend(self, model, context):
        raise AssertionError("the clashing plugin must never be used")


class BrokenExtend(VisualLead):
    name = "broken_extend"
    param = VisualLead.param.__class__("T_X", 0.4, 0.0, 5.0, "s", "never used")

    def unsuitable(self, model):
        return None

    def extend(self, model, context):
        raise KeyError("no such slot")
'''

ENTRY_POINTS = '''
[pilotsim.forcing_functions]
ramp = fake_clash:FakeRamp
explodes = fake_clash:Explodes
needs_missing = fake_missing_dependency:Thing

[pilotsim.effects]
visual_lead = fake_clash:FakeLead
broken_extend = fake_clash:BrokenExtend
'''


def _reset():
    FORCING.reset()
    EFFECTS.reset()


@pytest.fixture
def fake_plugins(tmp_path, monkeypatch):
    """A distribution ``fake-clash`` 1.0 on sys.path offering a `ramp`, a `visual_lead`, a forcing
    function whose signal raises, an effect whose extend raises and one whose import fails."""
    (tmp_path / "fake_clash.py").write_text(textwrap.dedent(FAKE_MODULE))
    info = tmp_path / "fake_clash-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-clash\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    _reset()
    yield tmp_path
    monkeypatch.undo()
    sys.modules.pop("fake_clash", None)
    _reset()


def _problems():
    return {(p.name, p.kind): p for p in FORCING.load()[1] + EFFECTS.load()[1]}


def test_builtins_keep_their_names_and_clashes_are_reported_once(fake_plugins):
    probs = _problems()
    for name in ("ramp", "visual_lead"):
        p = probs[(name, "clash")]
        assert f"pilotsim {__version__}" in p.reason and "fake-clash 1.0" in p.reason and "built-in is used" in p.reason
        assert p.distributions == ("fake-clash",)
    assert sum(1 for (n, _) in probs if n in ("ramp", "visual_lead")) == 2  # once each, not once per distribution
    assert "fake_missing_dependency" in probs[("needs_missing", "load")].reason
    # the built-ins work
    assert FORCING.load()[0]["ramp"].distribution == "pilotsim"
    assert EFFECTS.load()[0]["visual_lead"].distribution == "pilotsim"
    assert np.abs(create("ramp", {"rate": 3.0}).signal(np.arange(0, 90, 0.5), __import__(
        "pilotsim.forcing", fromlist=["x"]).ForcingContext())).max() > 0
    ext = safe_extend(get_effect("visual_lead"), get_model("visual-gain"), EffectContext())
    assert ext.visual_channel().lead == "T_L"


def test_two_third_party_plugins_clash_for_both(monkeypatch):
    """Where neither distribution is pilotsim's, the name is refused for both, reported once."""
    from pilotsim import plugins

    class EP:
        def __init__(self, dist, value):
            self.name, self.value = "twice", value
            self.dist = type("D", (), {"metadata": {"Name": dist}, "version": "2.0"})()

        def load(self):
            from pilotsim.forcing.builtin import Zero
            return Zero

    real = plugins.entry_points
    monkeypatch.setattr(plugins, "entry_points", lambda g: real(g) + ([EP("dist-a", "a:Z"), EP("dist-b", "b:Z")]
                                                                     if g == FORCING.group else []))
    _reset()
    try:
        found, problems = FORCING.load()
        clash = [p for p in problems if p.name == "twice"]
        assert "twice" not in found and len(clash) == 1
        assert clash[0].distributions == ("dist-a", "dist-b") and "neither is used" in clash[0].reason
        with pytest.raises(PilotsimError, match="forcing function 'twice' is unusable: name clash"):
            create("twice", {})
    finally:
        monkeypatch.undo()
        _reset()


def test_plugins_command_lists_each_problem_once_and_exits_nonzero(fake_plugins):
    r = CliRunner().invoke(cli, ["plugins", "--json"])
    assert r.exit_code == 1, r.output
    listing = json.loads(r.stdout)
    names = [(p["name"], p["kind"]) for p in listing["problems"]]
    assert sorted(names) == [("needs_missing", "load"), ("ramp", "clash"), ("visual_lead", "clash")]
    ramp = next(p for p in listing["plugins"]["pilotsim.forcing_functions"] if p["name"] == "ramp")
    assert ramp["distribution"] == "pilotsim"
    r = CliRunner().invoke(cli, ["plugins"])
    assert r.exit_code == 1
    assert sum("'ramp'" in ln for ln in r.stderr.splitlines()) == 1 and "fake-clash" in r.stderr and "needs_missing" in r.stderr


def test_commands_that_could_use_a_clashing_plugin_warn(fake_plugins, tmp_path):
    runner = CliRunner()
    out = tmp_path / "r.csv"
    r = runner.invoke(cli, ["simulate", "--target", "ramp", "--duration", "30", "--measurement-window", "25",
                            "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "forcing function plugin 'ramp' from fake-clash" in r.stderr and "built-in is used" in r.stderr
    _reset()
    r = runner.invoke(cli, ["sweep", "--conditions", "R3.0", "--realizations", "1", "--workers", "1",
                            "--store", str(tmp_path / "s.sqlite")])
    assert r.exit_code == 0, r.output
    assert r.stderr.count("plugin 'ramp' from fake-clash") == 1


def test_diagnose_candidates_keep_the_builtin_visual_lead_and_warn(fake_plugins, capsys):
    from pilotsim.diagnose import candidate_effects

    rec = simulate(RunConfig(seed=1, duration=30, measurement_window=25))
    names = candidate_effects(get_model("visual-gain"), rec, None).names
    assert "visual_lead" in names
    assert "effect plugin 'visual_lead' from fake-clash" in capsys.readouterr().err


def test_unknown_forcing_and_effect_parameters_list_the_valid_ones(tmp_path):
    with pytest.raises(PilotsimError, match=r"speed: unknown parameter.*valid parameters: amplitude, rate, starts"):
        create("ramp", {"speed": 3})
    r = CliRunner().invoke(cli, ["simulate", "--effect", "target_feedforward", "--effect-param", "K_f=1",
                                 "-o", str(tmp_path / "x.csv")])
    assert_one_error(r, "has no parameter 'K_f'")
    assert "K_ff, omega_ff, tau_ff" in r.output


def test_a_forcing_function_failing_in_use_is_one_line_naming_it(fake_plugins, tmp_path):
    r = CliRunner().invoke(cli, ["simulate", "--target", "explodes", "-o", str(tmp_path / "x.csv")])
    assert_one_error(r, "forcing function 'explodes' failed in signal: ZeroDivisionError: a plugin bug")
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sweep_with_a_failing_plugin_is_one_line_naming_it(fake_plugins, tmp_path, workers):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text('conditions = ["MS"]\nrealizations = 2\n[run]\nduration = 30.0\nmeasurement_window = 25.0\n'
                   '[run.disturbance]\nname = "explodes"\n')
    r = CliRunner().invoke(cli, ["sweep", "--config", str(cfg), "--workers", workers,
                                 "--store", str(tmp_path / "s.sqlite")])
    assert_one_error(r, "forcing function 'explodes' failed in signal: ZeroDivisionError")


def test_an_effect_failing_in_extend(fake_plugins, tmp_path):
    eff = get_effect("broken_extend")
    with pytest.raises(PluginFailure, match="effect 'broken_extend' failed in extend: KeyError") as info:
        safe_extend(eff, get_model("visual-gain"), EffectContext())
    assert info.value.plugin == "broken_extend" and isinstance(info.value, PilotsimError)
    import pickle
    again = pickle.loads(pickle.dumps(info.value))  # crosses process boundaries intact
    assert again.plugin == "broken_extend" and str(again) == str(info.value)
    r = CliRunner().invoke(cli, ["simulate", "--model", "visual-gain", "--effect", "broken_extend",
                                 "-o", str(tmp_path / "x.csv")])
    assert_one_error(r, "effect 'broken_extend' failed in extend: KeyError")


def test_a_nonlinearity_failing_in_use_names_its_effect():
    from pilotsim.models import OutputNonlinearity, Parameter

    def bad(u, k):
        return u[:-1]  # wrong shape

    m = get_model("visual-gain").extended("bad_shape", (Parameter("k", 1.0, 0.0, 2.0),),
                                          nonlinearities=(OutputNonlinearity("bad_shape", ("k",), bad),))
    with pytest.raises(PluginFailure, match="effect 'bad_shape': its output nonlinearity returned"):
        m.apply_nonlinearities(np.ones(10), m.nominal)


def test_the_documented_effect_api_is_the_real_one():
    """docs/plugins.md names the public model API and the effect protocol; each name must exist
    (and the built-ins must use no private model helpers, as a plugin cannot)."""

    import pilotsim.effects as effects_module
    import pilotsim.models as models

    root = ROOT
    text = (root / "docs" / "plugins.md").read_text()
    for name in ("Parameter", "Channel", "Sensor", "VisualGain", "OutputNonlinearity", "PilotModel", "resolve_sensor",
                 "linear_drift", "sigmoid_adaptation", "clip", "MOTION", "VISUAL", "SENSORS", "get_model", "PRESETS"):
        assert hasattr(models, name), name
        assert re.search(rf"\b{name}\b", text), f"{name} is not documented"
    for method in ("extended", "visual_channel", "replace_channel", "linear_part", "visual_factor",
                   "apply_nonlinearities", "vector", "as_dict"):
        assert callable(getattr(models.PilotModel, method)) and f".{method}" in text, method
    for method in ("parameters", "neutral", "unsuitable", "extend", "probes", "starts"):
        assert f"def {method}(self" in text, method
    assert hasattr(effects_module, "safe_extend") and "safe_extend(effect, model, context)" in text
    source = (root / "pilotsim" / "effects.py").read_text()
    for private in ("_with(", "object.__new__", "dataclasses.replace", "._nm(", "._channel(", "_sensor("):
        assert private not in source, private
