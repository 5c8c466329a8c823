"""The step loop of pilotsim.diagnose (workflow.py): which effect it names on data with a known
hidden effect, what it tests and leaves out, how it treats failing plugins and its own errors, and
its naming rule on given refits. A quick subset of benchmarks/validate_diagnose.py (the full
rates are measured there)."""

import inspect
import sys
import textwrap

import numpy as np
import pytest

from tests.helpers import shared_data
from pilotsim.diagnose import Candidate, candidate_effects, choose, diagnose, diagnose_file, refit_note
from pilotsim.effects import EFFECTS, discover
from pilotsim.errors import PilotsimError
from pilotsim.identify import Problem
from pilotsim.io import write_record
from pilotsim.models import get_model
from pilotsim.records import DataRecord, Experiment, FitResult, ForcingSpec, RunConfig
from pilotsim.simulate import simulate

R3 = ForcingSpec(name="ramp", params={"rate": 3.0})
SHORT = {"duration": 30.0, "measurement_window": 25.0}  # enough for the loop's bookkeeping, not for power

FAKE_EFFECTS = '''
from pilotsim.models import Parameter


class _Base:
    needs = ()
    description = "a test effect"

    def parameters(self, context):
        return (Parameter("K_fake", 0.5, 0.0, 1.0, "-", "a test parameter"),)

    def neutral(self, context):
        return {"K_fake": 0.0}

    def probes(self, context):
        return [{"K_fake": 1.0}]

    def unsuitable(self, model):
        return None

    def extend(self, model, context):
        return model.extended(self.name, self.parameters(context))


class Inert(_Base):
    """A parameter that changes nothing: its signature is zero, no direction to test along."""
    name = "inert"


class BrokenExtend(_Base):
    name = "broken_extend"

    def extend(self, model, context):
        raise RuntimeError("boom")


class BrokenUnsuitable(_Base):
    name = "broken_unsuitable"

    def unsuitable(self, model):
        raise RuntimeError("cannot tell")
'''


@pytest.fixture
def fake_effects(tmp_path, monkeypatch):
    """A distribution ``fake-effects`` 1.0 on sys.path offering the effects above (through the
    entry points, as any third-party plugin)."""
    (tmp_path / "fake_effects.py").write_text(textwrap.dedent(FAKE_EFFECTS))
    info = tmp_path / "fake_effects-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-effects\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[pilotsim.effects]\ninert = fake_effects:Inert\n"
                                           "broken_extend = fake_effects:BrokenExtend\n"
                                           "broken_unsuitable = fake_effects:BrokenUnsuitable\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    EFFECTS.reset()
    yield
    monkeypatch.undo()
    sys.modules.pop("fake_effects", None)
    EFFECTS.reset()


@pytest.fixture(scope="module")
def short_run():
    return simulate(RunConfig(seed=1, **SHORT))


# -- naming ------------------------------------------------------------------------------------------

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
    # a nested model cannot fit worse: every converged refit is at least as good as the model it
    # extends, on the same data (1e-9 relative: the solver's tolerances are 1e-10)
    refits = [c for c in before.candidates if c.converged]
    assert refits and all(c.cost <= before.cost * (1 + 1e-9) for c in refits), [(c.effect, c.cost) for c in refits]
    assert all(c.refit.model.endswith(c.effect) and c.refit.cost == c.cost for c in refits)
    # the step after is the named refit itself, and the fits behind the figures are the steps'
    assert after.fit == next(c.refit for c in before.candidates if c.effect == name)
    assert [f.result for f in d.fits] == [s.fit for s in d.steps]


def test_clean_data_name_nothing():
    d = diagnose(simulate(RunConfig(seed=14, target=R3, display="pursuit")), "pool2011")
    assert d.named_effects == [] and d.final_model == "pool2011"
    plugins = {"dead_band"} & set(discover()[0])  # the example plugin, where installed
    assert {c.effect for c in d.steps[0].candidates} == {"target_feedforward", "visual_lag", "gain_drift", "gain_adaptation",
                                                         "control_saturation"} | plugins


def test_a_base_model_with_effects_is_named_base_plus_effect():
    """``diagnose(record, "pool2011+target_feedforward")`` starts from the extended model, built for
    the record's plant (the feedforward inverts H_c): the base fit is identify's of that model."""
    from pilotsim.identify import identify

    rec = simulate(RunConfig(seed=11, target=R3, effects=["target_feedforward"], controlled_element="2/s^2"))
    d = diagnose(rec, "pool2011+target_feedforward", effects=["visual_lag"], max_steps=1)
    assert d.base_model == "pool2011+target_feedforward" and d.steps[0].model == d.base_model
    fit = identify(rec, "pool2011+target_feedforward")
    assert d.steps[0].fit.estimates == fit.estimates and d.steps[0].fit.controlled_element == "2/s^2"
    assert d.named_effects == []  # nothing else is hidden in it


def test_bad_input(short_run):
    with pytest.raises(PilotsimError, match="unknown effect 'nope'"):
        diagnose(short_run, "pool2011", effects=["nope"])
    with pytest.raises(PilotsimError, match=r"^alpha must be between 0 and 1 \(exclusive\), got 1.5$"):
        diagnose(short_run, "pool2011", alpha=1.5)
    with pytest.raises(PilotsimError, match="^max_steps must be 0 or more, got -1$"):
        diagnose(short_run, "pool2011", max_steps=-1)
    with pytest.raises(PilotsimError, match="base model must be linear and time-invariant"):
        diagnose(short_run, "pool2011+gain_drift")
    t = np.arange(3000) / 100
    no_ft = DataRecord(t=t, e=np.sin(t), x=np.cos(t), u=np.sin(2 * t))
    with pytest.raises(PilotsimError, match="needs signal\\(s\\) ft"):
        diagnose(no_ft, "pool2011", effects=["target_feedforward"])
    with pytest.raises(PilotsimError, match="cannot extend model"):
        diagnose(short_run, "pool2011", effects=["motion_feedback"])


def test_everything_after_the_base_model_is_keyword_only():
    params = inspect.signature(diagnose).parameters
    assert [p for p, v in params.items() if v.kind is not inspect.Parameter.KEYWORD_ONLY] == ["record", "base_model"]
    assert all(v.kind is inspect.Parameter.KEYWORD_ONLY for v in list(params.values())[2:])


def test_cphs2017_feedforward_is_found():
    """Real pursuit data (Yamagami et al.): a feedback-only model misses the feedforward."""
    from pilotsim.io import read_record

    path = shared_data("cphs2017/dp_20170901-100550_su17v3_fo_r-sos+E_d-sos+O_s49_p0a6_+1.csv")
    # the built-in candidates: each installed plugin effect (dead_band, ...) is one more candidate for
    # the family-wise correction, and on this trial that costs the test its significance (0.006 -> 0.014)
    builtin = ["target_feedforward", "motion_feedback", "visual_lag", "gain_drift", "control_saturation"]
    d = diagnose(read_record(path), "visual-lead", effects=builtin, max_steps=1)
    assert d.named_effects == ["target_feedforward"]
    assert d.steps[1].vaf > d.steps[0].vaf + 10  # measured 59.0 -> 80.2 %


def test_ae4320_compensatory_fixed_base_names_an_equalization():
    """Real compensatory, fixed-base data: feedforward and motion are impossible and not named;
    an equalization term is (measured: visual_lead, VAF 72.55 -> 73.12 %)."""
    from pilotsim.io import read_record

    rec = read_record(shared_data("ae4320/ae4320_dataset.mat"), group="identification")
    d = diagnose(rec, "visual-gain", max_steps=1, controlled_element="10.62*(s+0.99)/(s*(s^2+2.58*s+7.61))",
                 display="compensatory", motion=False)
    assert d.experiment_known and {e.effect for e in d.excluded} == {"target_feedforward", "motion_feedback"}
    assert d.named_effects[:1] in (["visual_lead"], ["visual_lag"])
    assert d.steps[1].cost <= d.steps[0].cost


# -- the candidates ------------------------------------------------------------------------------------

def test_the_experiment_rules_out_what_the_pilot_could_not_use(short_run):
    comp = Experiment(display="compensatory", motion=False)
    choice = candidate_effects(get_model("visual-gain"), short_run, None, comp)
    assert "target_feedforward" not in choice.names and "motion_feedback" not in choice.names
    assert "visual_lead" in choice.names
    assert {e.effect for e in choice.excluded} == {"target_feedforward", "motion_feedback"}
    assert choice.warnings == [] and choice.skipped == []
    asked = candidate_effects(get_model("visual-gain"), short_run, ["motion_feedback"], comp)
    assert asked.names == ["motion_feedback"] and asked.excluded == []
    assert len(asked.warnings) == 1 and "impossible in this experiment" in asked.warnings[0]


def test_a_failing_effect_is_skipped_and_effects_asked_for_are_not_exceeded(fake_effects):
    rec = simulate(RunConfig(seed=11, target=R3, effects=["target_feedforward"]))
    meta = {k: v for k, v in rec.metadata.items() if k not in ("display", "motion")}
    d = diagnose(rec.model_copy(update={"metadata": meta}), "pool2011",
                 effects=["broken_extend", "target_feedforward"], max_steps=3)
    out = d.to_json()  # nothing known about the experiment, and the JSON says so
    assert out["experiment"] == {"display": None, "motion": None} and out["experiment_known"] is False
    assert out["skipped"] == [{"effect": "broken_extend",
                               "error": "effect 'broken_extend' failed in extend: RuntimeError: boom"}]
    assert out["excluded"] == []
    assert any("broken_extend" in w for w in d.warnings)
    assert d.named_effects == ["target_feedforward"]
    # both asked-for effects are done (one added, one dropped): no step tests anything else
    assert len(d.steps) == 2 and d.steps[1].candidates == []
    assert {c.effect for c in d.steps[0].candidates} == {"target_feedforward"}


def test_a_plugin_failing_in_unsuitable_is_skipped_not_a_traceback(fake_effects, short_run):
    """``unsuitable`` was called raw: a plugin raising there crashed the diagnosis. Now it is that
    plugin's fault: skipped, warned about, listed; the diagnosis goes on (asked for or not)."""
    d = diagnose(short_run, "pool2011", effects=["broken_unsuitable", "visual_lag"], max_steps=1)
    assert [s.effect for s in d.skipped] == ["broken_unsuitable"]
    assert d.skipped[0].error == "effect 'broken_unsuitable' failed in unsuitable: RuntimeError: cannot tell"
    assert any("broken_unsuitable" in w and "dropped" in w for w in d.warnings)
    assert [c.effect for c in d.steps[0].candidates] == ["visual_lag"]
    everything = candidate_effects(get_model("pool2011"), short_run, None)
    assert "broken_unsuitable" not in everything.names and [s.effect for s in everything.skipped] == [
        "broken_unsuitable"]


def test_pilotsim_errors_in_a_refit_surface(monkeypatch, short_run):
    """A blanket ``except Exception`` turned pilotsim's own bugs into "skipped effect". Only a
    plugin's failure is skipped now: an error of pilotsim's (here: injected into the Jacobian of
    every extended model, which only the refits ask for) ends the diagnosis with that error."""
    real = Problem.jacobian

    def jacobian(self, theta):
        if "+" in self.model.name:
            raise ZeroDivisionError("a bug in pilotsim")
        return real(self, theta)

    monkeypatch.setattr(Problem, "jacobian", jacobian)
    with pytest.raises(ZeroDivisionError, match="a bug in pilotsim"):
        diagnose(short_run, "pool2011", effects=["visual_lag"], max_steps=1)


def test_no_usable_direction_is_no_index_error(fake_effects, short_run):
    """A candidate whose signature the base parameters can mimic (here: one that changes nothing)
    has no direction; with no direction at all the likelihood-ratio null was never appended to the
    caller's list and ``lr_null[0]`` raised IndexError. Now the step tests nothing, refits, and
    names nothing."""
    d = diagnose(short_run, "pool2011", effects=["inert"], max_steps=1)
    (c,) = d.steps[0].candidates
    assert (c.statistic, c.p_value, c.p_adjusted, c.best_probe, c.lr_p) == (0.0, 1.0, 1.0, None, None)
    assert d.steps[0].family_p == 1.0 and d.named_effects == []
    assert c.refit is not None and c.bic_gain < 0  # refitted: an inert parameter gains nothing


# -- the naming rule, on given refits ----------------------------------------------------------------

def _refit(cost: float, converged: bool = True) -> FitResult:
    return FitResult(model="pool2011+x", estimator="fast", estimates={"K_pv": 1.0}, std_errors={"K_pv": 0.1},
                     cost=cost, vaf=90.0, bic=0.0, n_samples=8192, fs=100.0, window=81.92, initial="zero",
                     converged=converged, n_evaluations=1, seconds=0.0)


def _candidate(effect: str, cost: float, bic_gain: float, converged: bool = True, lr_p: float | None = None):
    return Candidate(effect=effect, lr=bic_gain + 10, bic_gain=bic_gain, refit=_refit(cost, converged), lr_p=lr_p)


def test_a_non_converged_refit_cannot_name_an_effect():
    base = 1.0
    far_better = _candidate("a", 0.5, 500.0, converged=False)
    assert choose([far_better], base, significant=True, alpha=0.01) == (None, "score test")
    assert refit_note(far_better.refit, base) == "the refit did not converge: it cannot name the effect"
    plain = _candidate("b", 0.9, 20.0)
    assert choose([far_better, plain], base, significant=True, alpha=0.01) == ("b", "score test")
    assert refit_note(plain.refit, base) is None


def test_the_naming_rule():
    base = 1.0
    above = _candidate("above", base * (1 + 1e-6), 5.0)  # ended above the model it extends
    assert refit_note(above.refit, base).startswith("the refit ended above")
    worse_bic = _candidate("worse_bic", 0.99, -3.0)
    unrefitted = Candidate(effect="unrefitted", note="the refit failed")
    small, large = _candidate("small", 0.95, 40.0, lr_p=0.001), _candidate("large", 0.85, 30.0, lr_p=0.001)
    cands = [above, worse_bic, unrefitted, small, large]
    # significant: the largest BIC gain among refits that converged, fit no worse and gain BIC
    assert choose(cands, base, significant=True, alpha=0.01) == ("small", "score test")
    # not significant: only a refit removing >= 10 % of the residual power, with its LR's p < alpha
    assert choose(cands, base, significant=False, alpha=0.01) == ("large", "likelihood ratio")
    assert choose(cands, base, significant=False, alpha=0.0005) == (None, "likelihood ratio")
    no_p = _candidate("no_p", 0.5, 90.0)
    assert choose([no_p], base, significant=False, alpha=0.01) == (None, "likelihood ratio")
    tie = [_candidate("first", 0.9, 10.0), _candidate("second", 0.9, 10.0)]
    assert choose(tie, base, significant=True, alpha=0.01)[0] == "first"


# -- a file, and the validation on another -------------------------------------------------------------

@pytest.fixture(scope="module")
def saturated(tmp_path_factory):
    """A run with a control limit diagnosed from its file, and validated on a second run."""
    folder = tmp_path_factory.mktemp("sat")
    one = write_record(simulate(RunConfig(seed=12, effects=["control_saturation"])), folder / "one.csv")
    two = write_record(simulate(RunConfig(seed=22, effects=["control_saturation"])), folder / "two.csv")
    return one, two, diagnose_file(one, "pool2011", effects=["control_saturation"], max_steps=1, validate_on=two)


def test_diagnose_file_validates_every_step_on_another_run(saturated):
    """Each step's model evaluated on a second run without refitting: the same VAF and cost as that
    model's own problem on the run gives at the fitted parameters (a second computation)."""
    from pilotsim.io import read_record

    one, two, d = saturated
    assert d.file == str(one) and d.named_effects == ["control_saturation"]
    other = read_record(two)
    assert [v.model for v in d.validation] == ["pool2011", "pool2011+control_saturation"]
    for v, f in zip(d.validation, d.fits):
        problem = Problem(other, f.model, None, f.problem.initial)
        assert v.file == str(two) and v.vaf == problem.vaf(f.theta) and v.cost == float(problem.cost(f.theta))
    assert d.validation[1].vaf > d.validation[0].vaf  # the saturation carries over to the other run
    assert d.model_copy(update={"validation": None}).validate_on(other, file=str(two)) == d.validation


def test_the_json_keeps_the_keys_scripts_read(saturated):
    """Step and candidate keys that are now the fit's are still in the JSON, in their places."""
    d = saturated[2]
    out = d.to_json()
    assert list(out)[:7] == ["file", "base_model", "final_model", "named_effects", "alpha", "experiment",
                             "experiment_known"]
    step = out["steps"][0]
    assert list(step)[:8] == ["model", "added_effect", "parameters", "cost", "vaf", "bic", "converged",
                              "discrepancy"]
    fit = d.steps[0].fit
    assert (step["model"], step["parameters"], step["cost"], step["vaf"], step["bic"], step["converged"]) == (
        fit.model, fit.estimates, fit.cost, fit.vaf, fit.bic, fit.converged)
    c, cand = d.steps[0].candidates[0], step["candidates"][0]
    assert list(cand)[8:14] == ["lr", "bic_gain", "vaf", "cost", "parameters", "converged"]
    assert (cand["vaf"], cand["cost"], cand["converged"]) == (c.refit.vaf, c.refit.cost, c.refit.converged)
    assert list(cand["parameters"]) == ["u_max"] and "fits" not in out
    assert set(step["discrepancy"]) == {"residual_rms", "frequency", "correlation", "time", "amplitude"}
    assert out["validation"][1]["model"] == "pool2011+control_saturation"
