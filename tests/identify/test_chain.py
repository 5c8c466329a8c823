"""The chain-rule Jacobian of non-LTI models (pilotsim.identify.chain, Problem(jacobian="chain"))
against independent computations: the whole-output prediction and central differences of
Problem's default path, and a central difference of the chain rule's own gradient for the
curvature (the term Gauss-Newton leaves out of the cost's Hessian)."""

import numpy as np
import pytest

from pilotsim.effects import build_model
from pilotsim.errors import PilotsimError
from pilotsim.identify import Problem, local_solve, newton_solve
from pilotsim.records import RunConfig
from pilotsim.simulate import simulate

MODELS = ["pool2011+gain_drift", "pool2011+gain_adaptation", "pool2011+control_saturation", "pool2011+dead_band",
          "pool2011+gain_drift+control_saturation", "visual-lead+target_feedforward+gain_drift"]


@pytest.fixture(scope="module")
def record():
    return simulate(RunConfig(seed=0))


def problems(record, name):
    model = build_model(name, record=record)
    return model, Problem(record, model), Problem(record, model, jacobian="chain")


def off_nominal(model):
    """The nominal vector moved 5 % into the bounds on each parameter, so that no result rests
    on the nominal point's symmetries (a drift of nominal size, a limit that clips)."""
    return model.nominal + 0.05 * (model.upper - model.nominal) * np.where(np.arange(model.nominal.size) % 2, 1, -1) \
        * np.minimum(1.0, (model.nominal - model.lower) / np.maximum(model.upper - model.nominal, 1e-12))


@pytest.mark.parametrize("name", MODELS)
def test_chain_prediction_is_the_whole_output(record, name):
    """The chain rule's u_hat (the linear parts' evaluators, then g and F) is the whole-output
    prediction to rounding: 1e-10 of the largest |u_hat| (two orders of FFT and products)."""
    model, diff, chain = problems(record, name)
    theta = off_nominal(model)
    a, b = diff.predict(theta), chain.predict(theta)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-10 * np.max(np.abs(a)))


@pytest.mark.parametrize("name", MODELS)
def test_chain_jacobian_matches_central_differences(record, name):
    """Each column of the chain rule's Jacobian against the default central differences of the
    whole output: within 1e-5 of that column's largest entry (the differences' own truncation and
    rounding at step 1e-6 are about 1e-8 to 1e-6; a wrong term would be of order 1). A limit's kink
    can put single samples off by the difference quotient across it; no such sample may exceed it
    either at this point (the test would then need a tolerance per sample, and says so)."""
    model, diff, chain = problems(record, name)
    theta = off_nominal(model)
    j_fd, j_cr = diff.jacobian(theta), chain.jacobian(theta)
    assert j_cr.shape == j_fd.shape
    scale = np.max(np.abs(j_fd), axis=0)
    assert np.all(scale > 0)
    err = np.max(np.abs(j_cr - j_fd), axis=0) / scale
    assert np.all(err < 1e-5), dict(zip(model.names, err))


@pytest.mark.parametrize("name", MODELS)
def test_chain_curvature_matches_the_gradient_difference(record, name):
    """sum_t r_t d^2 u_hat_t / d theta^2 (Problem.curvature on a chain problem) against the central
    difference of J^T r: d(J^T r)/d theta_k = C[:, k] - (J^T J)[:, k]. Exact for the built-in
    effects (piecewise-linear F, g linear in its parameters), so the difference's own error is
    the tolerance: 1e-3 of C's largest entry (step 1e-5 relative on a smooth function: truncation
    about 1e-10, rounding about 1e-6 of J^T J, which is larger than C; a kink crossed by the step
    moves single samples only)."""
    model, _, chain = problems(record, name)
    theta = off_nominal(model)
    r = chain.residuals(theta)
    jac, c = chain.jacobian_rows_and_curvature(theta, r)
    assert np.allclose(c, c.T, rtol=0, atol=1e-12 * np.max(np.abs(c)))
    jtj = jac @ jac.T
    numeric = np.empty_like(c)
    for k in range(theta.size):
        h = 1e-5 * max(abs(theta[k]), 1e-3 * (model.upper[k] - model.lower[k]))
        up, dn = theta.copy(), theta.copy()
        up[k] += h
        dn[k] -= h
        g_up = chain.jacobian_rows(up) @ chain.residuals(up)
        g_dn = chain.jacobian_rows(dn) @ chain.residuals(dn)
        numeric[:, k] = (g_up - g_dn) / (2 * h) + jtj[:, k]
    np.testing.assert_allclose(c, numeric, rtol=0, atol=1e-3 * np.max(np.abs(jtj)))


@pytest.mark.parametrize("name", ["pool2011+gain_drift", "pool2011+control_saturation"])
def test_newton_solve_reaches_the_local_solve_optimum(record, name):
    """newton_solve (exact-Hessian LM on the chain problem) and local_solve (trust-region
    Gauss-Newton on the differences) from the same start end at one optimum of one cost: the
    same cost to 1e-6 relative, and the same prediction to 1e-4 of its largest value (the
    parameters themselves need not agree: a limit above every predicted |u| leaves the cost flat
    in it, as this record's saturation, which it does not contain, does)."""
    model, diff, chain = problems(record, name)
    start = off_nominal(model)
    a, b = local_solve(diff, start), newton_solve(chain, start)
    assert b.converged
    assert b.cost <= a.cost * (1 + 1e-6)
    assert b.cost == pytest.approx(a.cost, rel=1e-6)
    ua, ub = diff.predict(a.theta), diff.predict(b.theta)
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-4 * np.max(np.abs(ua)))


def test_jacobian_must_be_named(record):
    with pytest.raises(PilotsimError, match="jacobian must be differences or chain"):
        Problem(record, build_model("pool2011"), jacobian="exact")


def test_identify_keeps_the_differences(record):
    """A problem made without the option differentiates a non-LTI model by the differences (the
    identify estimators' numbers stay as they were): no chain rule behind it."""
    model = build_model("pool2011+gain_drift", record=record)
    assert Problem(record, model).chain is None
    assert Problem(record, model, jacobian="chain").chain is not None
