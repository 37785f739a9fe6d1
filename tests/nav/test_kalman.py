"""Generic Kalman algebra: analytic identities and chi^2 consistency on a linear system."""
import numpy as np
import pytest

from nav import kalman
from nav.jit import matmul
from nav.stats import chi2_cdf, chi2_ppf


def test_sequential_update_equals_batch_and_information_forms():
    rng = np.random.default_rng(3)
    n, m = 8, 3
    L = rng.normal(size=(n, n))
    P = L @ L.T + n * np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    x0, z = rng.normal(size=n), rng.normal(size=m)
    x, P_post = kalman.update(x0, P, z, H, R)
    # all rows at once: K = P H^T S^-1
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    P_info = np.linalg.inv(np.linalg.inv(P) + H.T @ np.linalg.inv(R) @ H)
    # exact expressions of the same posterior: equal to round-off (cond(P) ~ 10)
    assert np.allclose(P_post, P_info, rtol=1e-10, atol=1e-12)
    assert np.allclose(x, x0 + K @ (z - H @ x0), rtol=1e-10, atol=1e-12)
    assert np.array_equal(P_post, P_post.T)


def test_compiled_products_match_numpy():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(18, 18)) * (rng.uniform(size=(18, 18)) < 0.3)   # sparse like F
    B = rng.normal(size=(18, 12))
    # the zero-skipping loop is a plain product: equal to BLAS up to summation order
    assert np.allclose(matmul(A, B), A @ B, rtol=1e-13, atol=1e-13)
    assert np.allclose(matmul(A, A.T), A @ A.T, rtol=1e-13, atol=1e-13)     # strided operand
    L = rng.normal(size=(18, 18))
    P = L @ L.T
    Qd = np.diag(rng.uniform(size=18))
    Phi = np.eye(18) + 0.1 * A
    P1 = kalman.predict(P, Phi, Qd)
    # the upper triangle, mirrored: exactly symmetric, and the dense product to round-off
    assert np.array_equal(P1, P1.T)
    assert np.allclose(P1, Phi @ P @ Phi.T + Qd, rtol=1e-12, atol=1e-12)


def test_propagation_by_blocks_equals_the_dense_one():
    # 18 model states and 6 constants stepping states 12-17 by their gains (one zero, as at
    # the first epoch): the blockwise prediction is the dense Phi P Phi^T + Qd of embed's
    # Phi, to round-off (|P| ~ 24, products of ~50 terms)
    rng = np.random.default_rng(1)
    k, n = 18, 24
    F = rng.normal(size=(k, k)) * 0.3
    G, Q = rng.normal(size=(k, 12)), np.diag(rng.uniform(size=12))
    L = rng.normal(size=(n, n))
    P = L @ L.T
    coupled, gain = np.arange(12, 18), rng.normal(size=6)
    gain[2] = 0.0
    P1, Phi = kalman.propagate(P, F, G, Q, 0.1, coupled, gain)
    A, Qd_model = kalman.discretise(F, G, Q, 0.1)
    Phi_dense, Qd = kalman.embed(A, coupled, gain, n), np.zeros((n, n))
    Qd[:k, :k] = Qd_model
    assert np.array_equal(Phi, Phi_dense)
    assert np.allclose(P1, Phi_dense @ P @ Phi_dense.T + Qd, rtol=0, atol=1e-12)
    assert np.array_equal(P1, P1.T)
    # the gated update: taken within the gate, refused (unchanged) beyond it
    H, R = np.zeros((1, n)), np.array([[0.5]])
    H[0, 3] = 1.0
    z = np.array([1.0])
    nis = z[0] ** 2 / (P1[3, 3] + 0.5)
    x, _, taken = kalman.gated_update(np.zeros(n), P1, z, H, R, 1.01 * nis)
    assert taken and x[3] != 0.0
    x, P2, taken = kalman.gated_update(np.zeros(n), P1, z, H, R, 0.99 * nis)
    assert not taken and not x.any() and P2 is P1


def test_update_refuses_correlated_noise():
    # rows are applied one at a time, which is only the batch update for independent rows
    R = np.array([[1.0, 0.5], [0.5, 1.0]])
    with pytest.raises(ValueError, match="diagonal"):
        kalman.update(np.zeros(2), np.eye(2), np.zeros(2), np.eye(2), R)


def test_constant_velocity_filter_is_chi2_consistent():
    """A filter matched to its system: NIS ~ chi^2(m); its time average must fall inside
    the two-sided 99 % band of chi^2(N m) / N."""
    rng = np.random.default_rng(4)
    dt, q, r = 0.1, 0.5, 0.3
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    G = np.array([[0.0], [1.0]])
    Phi, Qd = kalman.discretise(F, G, np.array([[q]]), dt)
    H, R = np.array([[1.0, 0.0]]), np.array([[r * r]])
    x_true = np.zeros(2)
    x, P = np.zeros(2), np.eye(2)
    nis = []
    L = np.linalg.cholesky(Qd + 1e-15 * np.eye(2))
    for _ in range(3000):
        x_true = Phi @ x_true + L @ rng.normal(size=2)
        x, P = Phi @ x, kalman.predict(P, Phi, Qd)
        z = H @ x_true + r * rng.normal(size=1)
        nis.append(kalman.innovation(x, P, z, H, R)[2])
        x, P = kalman.update(x, P, z, H, R)
    N = len(nis) - 100                                  # after the initial transient
    total = float(np.sum(nis[100:]))
    assert chi2_ppf(0.005, N) < total < chi2_ppf(0.995, N)


def test_chi2_helpers_match_known_values():
    # tabulated quantiles (Abramowitz & Stegun, table 26.8)
    assert abs(chi2_ppf(0.95, 6) - 12.592) < 1e-3
    assert abs(chi2_ppf(0.025, 6) - 1.237) < 1e-3
    assert abs(chi2_ppf(0.99, 1) - 6.635) < 1e-3
    assert abs(chi2_cdf(chi2_ppf(0.3, 40), 40) - 0.3) < 1e-9
