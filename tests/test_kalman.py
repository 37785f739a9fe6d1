"""Generic Kalman algebra: analytic identities and chi^2 consistency on a linear system."""
import numpy as np

from nav import kalman
from nav.stats import chi2_cdf, chi2_ppf


def test_update_equals_information_form():
    rng = np.random.default_rng(3)
    n, m = 8, 3
    L = rng.normal(size=(n, n))
    P = L @ L.T + n * np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    u = kalman.update(np.zeros(n), P, rng.normal(size=m), H, R)
    P_info = np.linalg.inv(np.linalg.inv(P) + H.T @ np.linalg.inv(R) @ H)
    # two exact expressions of the same posterior: equal to round-off (cond(P) ~ 10)
    assert np.allclose(u.P, P_info, rtol=1e-10, atol=1e-12)
    # scalar path (division) against the matrix path
    u1 = kalman.update(np.zeros(n), P, np.array([0.7]), H[:1], R[:1, :1])
    K = P @ H[:1].T / (H[:1] @ P @ H[:1].T + R[:1, :1])
    assert np.allclose(u1.dx, (K * 0.7).ravel(), rtol=1e-12)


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
        u = kalman.update(x, P, z, H, R)
        x, P = x + u.dx, u.P
        nis.append(u.nis)
    N = len(nis) - 100                                  # after the initial transient
    total = float(np.sum(nis[100:]))
    assert chi2_ppf(0.005, N) < total < chi2_ppf(0.995, N)


def test_chi2_helpers_match_known_values():
    # tabulated quantiles (Abramowitz & Stegun, table 26.8)
    assert abs(chi2_ppf(0.95, 6) - 12.592) < 1e-3
    assert abs(chi2_ppf(0.025, 6) - 1.237) < 1e-3
    assert abs(chi2_ppf(0.99, 1) - 6.635) < 1e-3
    assert abs(chi2_cdf(chi2_ppf(0.3, 40), 40) - 0.3) < 1e-9
