"""The gain_adaptation effect (a sigmoid in the visual gain) and how diagnose tells it from a linear
drift: its factor and derivatives, the same adaptation as pilotsim's sigmoid schedule, a noise-free
refit that recovers it, the rule that names it over gain_drift, and that diagnose reads no truth.
The rates at which it is named are measured in benchmarks/validate_adaptation.py."""

import numpy as np
import pytest

from pilotsim import defaults
from pilotsim.diagnose import Candidate, choose, diagnose, effect_starts, fit_base
from pilotsim.diagnose.refit import FitSetup, refit
from pilotsim.effects import EffectContext, build_model, get_effect, safe_extend
from pilotsim.errors import PilotsimError, PluginFailure
from pilotsim.models import get_model, sigmoid_adaptation
from pilotsim.plant import plant_of
from pilotsim.records import DataRecord, FitResult, ForcingSpec, RunConfig
from pilotsim.simulate import simulate

MS = ForcingSpec(name="multisine")
RUN_START = defaults.DURATION - defaults.MEASUREMENT_WINDOW  # the window of the paper's run, s
N_WIN = int(round(defaults.MEASUREMENT_WINDOW * defaults.FS))
CENTRE = RUN_START + (N_WIN - 1) / 2 / defaults.FS  # tau = 0: the centre of the window's samples


def effect_values(before: float, after: float, midpoint: float, rate: float) -> dict[str, float]:
    """A sigmoid schedule of K_pv (s, 1/s) as the effect's parameters (K_pv the gain at the midpoint)."""
    return {"K_pv": (before + after) / 2, "K_adapt": 2 * (after - before) / (after + before),
            "mid_adapt": (midpoint - CENTRE) / defaults.MEASUREMENT_WINDOW,
            "rate_adapt": rate * defaults.MEASUREMENT_WINDOW}


SCHEDULE = {"before": 1.0, "after": 1.7, "midpoint": 58.0, "rate": 0.8}  # values no other test uses


def test_the_factor_goes_from_before_to_after_through_its_midpoint():
    """g = 1 + k (logistic - 1/2): 1 - k/2 long before the midpoint, 1 + k/2 long after, 1 at it;
    exact to rounding (1e-12)."""
    k, m, r = 0.6, 0.1, 50.0
    assert sigmoid_adaptation(np.array(m), k, m, r) == pytest.approx(1.0, abs=1e-12)
    assert sigmoid_adaptation(np.array(-10.0), k, m, r) == pytest.approx(1 - k / 2, abs=1e-12)
    assert sigmoid_adaptation(np.array(10.0), k, m, r) == pytest.approx(1 + k / 2, abs=1e-12)
    # 10 to 90 % of the change within 2 ln 9 / rate
    half = np.log(9.0) / r
    lo, hi = sigmoid_adaptation(np.array([m - half, m + half]), k, m, r)
    assert (lo - (1 - k / 2)) / k == pytest.approx(0.1, abs=1e-12) and (hi - (1 - k / 2)) / k == pytest.approx(0.9)


def test_the_factor_derivatives_are_the_analytic_ones():
    """dg/dk = s - 1/2, dg/dm = -k r s (1 - s), dg/dr = k (tau - m) s (1 - s) against central differences
    of the function (step 1e-6 relative: truncation about 1e-12, rounding about 1e-10 of g'; tolerance
    1e-7 of the largest). The chain rule's Jacobian and curvature of pool2011+gain_adaptation against
    those of the whole output are in tests/identify/test_chain.py."""
    tau = np.linspace(-0.6, 0.5, 400)
    k, m, r = -0.7, -0.15, 30.0
    s = 1 / (1 + np.exp(-r * (tau - m)))
    analytic = [s - 0.5, -k * r * s * (1 - s), k * (tau - m) * s * (1 - s)]
    theta = np.array([k, m, r])
    for i, want in enumerate(analytic):
        h = 1e-6 * max(abs(theta[i]), 1e-2)
        up, dn = theta.copy(), theta.copy()
        up[i] += h
        dn[i] -= h
        got = (sigmoid_adaptation(tau, *up) - sigmoid_adaptation(tau, *dn)) / (2 * h)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-7 * np.max(np.abs(want)), err_msg=f"parameter {i}")


def test_the_effect_is_the_simulators_sigmoid_schedule():
    """The same adaptation two ways, without remnant: the effect through the time-stepping simulator,
    the schedule of K_pv through the exact scheduled one (a gain multiplies its channel's output in
    both). They agree to 0.5 % of the signals' RMS, the time-stepping loop's own accuracy on an LTI
    model (tests/core/test_effects.py: measured 0.13-0.33 %; here 0.36 % on u). (With remnant the two
    differ by their remnant's scale too: the time-stepping path sets K_n from the run without the
    effect, the scheduled one from the scheduled run.)"""
    values = effect_values(**SCHEDULE)
    eff = simulate(RunConfig(seed=3, effects=["gain_adaptation"], params=values, remnant_ratio=0.0))
    sched = simulate(RunConfig(seed=3, schedule={"K_pv": {"kind": "sigmoid", **SCHEDULE}}, remnant_ratio=0.0))
    for k in ("u", "e", "x"):
        a, b = getattr(eff, k), getattr(sched, k)
        rel = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))
        assert rel < 0.005, f"{k}: {100 * rel:.3f} %"


def test_a_noise_free_adaptation_is_recovered_by_the_refit():
    """Noise-free data from the exact scheduled simulator, K_pv 1.0 -> 1.7 at 58 s, rate 0.8/s: the
    base fit misses the change, the refit of gain_adaptation finds it from its own starts. The floor
    is the simulator's against the model's FFT prediction: the same record with before = after is
    fitted by pool2011 to a cost of 2.6e-9, here the refit to 8.4e-10 = 1e-5 of the base fit's.
    Tolerances (measured: levels 2e-5 relative, midpoint 1.4e-4 s, rate 1e-5): 1e-4 of the base
    cost, 1e-3 relative on the levels and the rate, 0.01 s (a sample) on the midpoint."""
    rec = simulate(RunConfig(seed=4, remnant_ratio=0.0, schedule={"K_pv": {"kind": "sigmoid", **SCHEDULE}}))
    setup = FitSetup(rec, None, "auto", 0, plant_of(rec.metadata))
    base = fit_base(get_model("pool2011"), setup)
    eff, ctx = get_effect("gain_adaptation"), EffectContext(u_peak=float(np.max(np.abs(rec.u))))
    fit = refit(base, safe_extend(eff, base.model, ctx), eff, ctx, setup)
    est = fit.result.estimates
    assert fit.converged and fit.cost < 1e-4 * base.cost, (fit.cost, base.cost)
    before, after = est["K_pv"] * (1 - est["K_adapt"] / 2), est["K_pv"] * (1 + est["K_adapt"] / 2)
    assert before == pytest.approx(SCHEDULE["before"], rel=1e-3) and after == pytest.approx(SCHEDULE["after"], rel=1e-3)
    assert CENTRE + est["mid_adapt"] * defaults.MEASUREMENT_WINDOW == pytest.approx(SCHEDULE["midpoint"], abs=0.01)
    assert est["rate_adapt"] / defaults.MEASUREMENT_WINDOW == pytest.approx(SCHEDULE["rate"], rel=1e-3)


def test_the_refit_starts_include_the_effects_own_grid():
    base = fit_base(get_model("pool2011"), FitSetup(simulate(RunConfig(seed=2)), None, "auto", 0,
                                                    plant_of({})))
    eff, ctx = get_effect("gain_adaptation"), EffectContext()
    ext = eff.extend(base.model, ctx)
    starts = effect_starts(base, ext, eff, ctx, seed=0)
    own = eff.starts(ctx)
    assert len(starts) == 16 + len(own) + 1 and starts[-1, ext.index["K_adapt"]] == 0.0
    got = {tuple(row[[ext.index[k] for k in ("K_adapt", "mid_adapt", "rate_adapt")]]) for row in starts[16:-1]}
    assert got == {(p["K_adapt"], p["mid_adapt"], p["rate_adapt"]) for p in own}

    class Wrong:
        name = "wrong"

        def parameters(self, context):
            return eff.parameters(context)

        def neutral(self, context):
            return eff.neutral(context)

        def starts(self, context):
            return [{"K_nothing": 1.0}]

    with pytest.raises(PluginFailure, match="its start names 'K_nothing'"):
        effect_starts(base, ext, Wrong(), ctx, seed=0)


def test_it_is_unsuitable_where_the_visual_gain_varies_or_is_absent():
    eff = get_effect("gain_adaptation")
    drift = build_model("pool2011+gain_drift")
    assert eff.unsuitable(drift) == "the model's visual gain varies already"
    assert get_effect("gain_drift").unsuitable(build_model("pool2011+gain_adaptation")) == "the model drifts already"
    no_visual = get_model("pool2011").extended("x", channels=(get_model("pool2011").channels[1],))
    assert eff.unsuitable(no_visual) == "the model has no visual channel"
    with pytest.raises(PilotsimError, match="K_adapt=3 outside its bounds"):
        simulate(RunConfig(effects=["gain_adaptation"], params={"K_adapt": 3.0}))


def _candidate(effect, cost, bic, beyond=None, beyond_p=None):
    fit = FitResult(model=f"pool2011+{effect}", estimator="fast", estimates={"K_pv": 1.0}, std_errors={"K_pv": 0.1},
                    cost=cost, vaf=90.0, bic=0.0, n_samples=8192, fs=100.0, window=81.92, initial="zero",
                    converged=True, n_evaluations=1, seconds=0.0)
    return Candidate(effect=effect, lr=bic + 10, bic_gain=bic, refit=fit, beyond=beyond, beyond_p=beyond_p)


def test_the_adaptation_is_named_over_the_drift_only_where_its_test_says_so():
    """The BIC gain of a coloured residual favours the effect with more parameters: between an
    effect and one it generalises, the general one's p beyond the other decides."""
    base = 1.0
    drift = _candidate("gain_drift", 0.8, 100.0)
    for p, named in ((0.001, "gain_adaptation"), (0.2, "gain_drift")):
        for bic in (90.0, 300.0):  # whatever the BIC gains say
            adapt = _candidate("gain_adaptation", 0.7, bic, beyond="gain_drift", beyond_p=p)
            assert choose([drift, adapt], base, significant=True, alpha=0.01)[0] == named, (p, bic)
    # without the drift among the qualifying refits the adaptation stands on its own
    adapt = _candidate("gain_adaptation", 0.7, 90.0, beyond="gain_drift", beyond_p=0.2)
    assert choose([adapt], base, significant=True, alpha=0.01)[0] == "gain_adaptation"
    other = _candidate("visual_lag", 0.75, 200.0)
    assert choose([drift, adapt, other], base, significant=True, alpha=0.01)[0] == "visual_lag"


@pytest.fixture(scope="module")
def adapted() -> DataRecord:
    """A pursuit, moving-base record (every candidate competes) whose K_pv rises 2.6-fold at 40 s."""
    return simulate(RunConfig(seed=8, target=MS, display="pursuit", motion=True,
                              schedule={"K_pv": {"kind": "sigmoid", "before": 0.9, "after": 2.34, "midpoint": 40.0,
                                                 "rate": 1.5}}))


def test_diagnose_names_the_adaptation_and_reads_no_truth(adapted):
    """Named first, and the diagnosis is the same (every candidate's numbers) with the truth the
    record carries (``schedule``, ``parameters``) removed from its metadata."""
    assert "schedule" in adapted.metadata and "parameters" in adapted.metadata
    d = diagnose(adapted, "pool2011", max_steps=1)
    assert d.named_effects == ["gain_adaptation"], d.steps[0].candidates
    cand = next(c for c in d.steps[0].candidates if c.effect == "gain_adaptation")
    assert cand.beyond == "gain_drift" and cand.beyond_p is not None and cand.beyond_p < 0.01
    blind = adapted.model_copy(update={"metadata": {k: v for k, v in adapted.metadata.items()
                                                    if k not in ("schedule", "parameters")}})
    again = diagnose(blind, "pool2011", max_steps=1)
    assert again.named_effects == d.named_effects
    strip = [{k: v for k, v in c.model_dump().items() if k != "refit"} for c in d.steps[0].candidates]
    assert strip == [{k: v for k, v in c.model_dump().items() if k != "refit"} for c in again.steps[0].candidates]
    assert [c.refit.estimates for c in d.steps[0].candidates if c.refit] == \
        [c.refit.estimates for c in again.steps[0].candidates if c.refit]
