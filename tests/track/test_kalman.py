"""The tracker's Kalman filter against independent computations: the log-likelihood against the
dense Gaussian density of the stacked samples, its gradient in log q against central
differences, the filter and smoother with no process noise against the batch posterior, and the
AR noise model against a process with known coefficients."""

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.stats import multivariate_normal

from pilotsim.track import kalman
from pilotsim.track.noise import fit_noise


def _problem(seed=0, K=5, L=4, n=2):
    """A small random-walk regression y_k = H_k theta_k + noise, its Linearised terms (at 0) and
    the stacked data."""
    rng = np.random.default_rng(seed)
    H = rng.standard_normal((K, L, n))
    y = rng.standard_normal((K, L))
    lin = kalman.Linearised(np.zeros((K, n)), np.einsum("kai,kaj->kij", H, H), np.einsum("kai,ka->ki", H, y),
                            np.einsum("ka,ka->k", y, y), L)
    return H, y, lin


def _dense_loglik(H, y, m0, P0, q, r, dt):
    K, L, n = H.shape
    C = np.zeros((K * n, K * n))  # Cov(theta_j, theta_k) = P0 + min(j, k) Q
    for j in range(K):
        for k in range(K):
            C[j * n:(j + 1) * n, k * n:(k + 1) * n] = P0 + min(j, k) * np.diag(q * dt)
    X = np.zeros((K * L, K * n))
    for k in range(K):
        X[k * L:(k + 1) * L, k * n:(k + 1) * n] = H[k]
    cov = X @ C @ X.T + r * np.eye(K * L)
    return multivariate_normal(X @ np.tile(m0, K), cov).logpdf(y.ravel())


def test_loglik_equals_the_dense_gaussian_density():
    # the filter's prediction-error decomposition must equal log N(y; X m0, X C X' + r I) exactly (rounding)
    H, y, lin = _problem()
    m0, P0, q, r, dt = np.array([0.3, -0.2]), np.diag([0.5, 0.8]), np.array([0.2, 0.05]), 0.7, 0.5
    res = kalman.run(lin, m0, P0, q, r, dt)
    assert res.loglik == pytest.approx(_dense_loglik(H, y, m0, P0, q, r, dt), rel=1e-10)


def test_gradient_in_log_q_equals_central_differences():
    # Fisher's identity through the smoother's moments; differences of the exact log-likelihood (step 1e-5,
    # truncation ~1e-10 relative)
    _, _, lin = _problem(seed=3, K=8)
    m0, P0, r, dt = np.zeros(2), np.eye(2), 0.9, 0.5
    q = np.array([0.3, 0.02])
    grad = kalman.gradient_log_q(kalman.run(lin, m0, P0, q, r, dt), q, dt)
    h = 1e-5
    for i in range(2):
        up, dn = np.log(q).copy(), np.log(q).copy()
        up[i] += h
        dn[i] -= h
        fd = (kalman.run(lin, m0, P0, np.exp(up), r, dt).loglik - kalman.run(lin, m0, P0, np.exp(dn), r, dt).loglik)
        assert grad[i] == pytest.approx(fd / (2 * h), rel=1e-6)


def test_no_process_noise_gives_the_batch_posterior_everywhere():
    # q = 0: one constant theta; posterior precision P0^-1 + sum H'H / r, mean from the normal equations
    _, _, lin = _problem(seed=5, K=6)
    m0, P0, r = np.array([0.1, 0.4]), np.diag([2.0, 3.0]), 0.5
    precision = np.linalg.inv(P0) + lin.hth.sum(axis=0) / r
    mean = np.linalg.solve(precision, np.linalg.inv(P0) @ m0 + lin.g.sum(axis=0) / r)
    res = kalman.run(lin, m0, P0, np.zeros(2), r, 1.0)
    np.testing.assert_allclose(res.m_filt[-1], mean, rtol=1e-10)
    np.testing.assert_allclose(res.m_smooth, np.tile(mean, (6, 1)), rtol=1e-9)
    np.testing.assert_allclose(res.P_smooth[0], np.linalg.inv(precision), rtol=1e-9)


def test_noise_model_recovers_a_known_ar_process():
    # AR(2) with a spectrum of small dynamic range (the floor at 1 % of the peak is not reached):
    # coefficients within 0.03 (their sampling sd at N = 40000 is ~0.005; Welch's bias is smaller still)
    rng = np.random.default_rng(11)
    e = rng.standard_normal(40000)
    r = lfilter([1.0], [1.0, -0.5, 0.2], e)
    model = fit_noise(r, 100.0)
    assert model.order >= 2
    np.testing.assert_allclose(model.ar[:3], [1.0, -0.5, 0.2], atol=0.03)
    assert model.variance == pytest.approx(1.0, rel=0.05)


def test_jump_gain_in_closed_form_equals_a_filter_pass():
    # the backward information filter's closed form of loglik(J) (pilotsim.track.jumps) against running the
    # filter with the extra variance in that one step; exact to rounding
    from pilotsim.track import jumps

    H, y, lin = _problem(seed=9, K=12, L=5, n=3)
    lin = kalman.Linearised(np.random.default_rng(1).standard_normal((12, 3)) * 0.1, lin.hth, lin.g, lin.e0, 5)
    m0, P0, q, r, dt = np.zeros(3), np.eye(3), np.array([0.1, 0.02, 0.3]), 0.8, 0.5
    res = kalman.run(lin, m0, P0, q, r, dt)
    L, eta = jumps.backward_information(lin, np.tile(q * dt, (12, 1)), r)
    for k, i, J in [(3, 1, 0.7), (7, 0, 2.0), (11, 2, 0.05)]:
        extra = np.zeros((12, 3))
        extra[k, i] = J
        direct = kalman.run(lin, m0, P0, q[None] + extra / dt, r, dt, smooth=False).loglik - res.loglik
        S = res.P_pred[k].copy()
        b = eta[k] - L[k] @ res.m_pred[k]
        S2 = S.copy()
        S2[i, i] += J
        closed = jumps.log_density_term(S2, L[k], b) - jumps.log_density_term(S, L[k], b)
        assert closed == pytest.approx(direct, rel=1e-9, abs=1e-12)


def test_per_block_process_noise_equals_the_dense_gaussian_density():
    H, y, lin = _problem(seed=4, K=4, L=3, n=2)
    m0, P0, r, dt = np.zeros(2), np.eye(2), 0.6, 0.5
    q_blocks = np.array([[0.1, 0.2], [0.1, 0.2], [3.0, 0.2], [0.1, 0.2]])  # a large step into block 2
    K, L_, n = H.shape
    C = np.zeros((K * n, K * n))
    steps = np.cumsum(np.vstack([np.zeros(n), q_blocks[1:] * dt]), axis=0)  # Var of the walk up to block k
    for j in range(K):
        for k in range(K):
            C[j * n:(j + 1) * n, k * n:(k + 1) * n] = P0 + np.diag(steps[min(j, k)])
    X = np.zeros((K * L_, K * n))
    for k in range(K):
        X[k * L_:(k + 1) * L_, k * n:(k + 1) * n] = H[k]
    dense = multivariate_normal(np.zeros(K * L_), X @ C @ X.T + r * np.eye(K * L_)).logpdf(y.ravel())
    assert kalman.run(lin, m0, P0, q_blocks, r, dt).loglik == pytest.approx(dense, rel=1e-10)
