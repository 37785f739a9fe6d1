"""Generic linear Kalman algebra: discretisation, prediction, Joseph-form update.

Knows nothing about navigation: states, measurements and noises are plain arrays.
Letters: F (continuous system), G (noise input), Q (noise spectral density), Phi and Qd
(their discrete equivalents over dt), H, R (measurement), P (covariance), K (gain),
nu (innovation), S (its covariance).
"""
from dataclasses import dataclass

import numpy as np


def discretise(F, G, Q, dt):
    """(Phi, Qd) over dt, to third order in F dt.

    Phi = I + F dt + (F dt)^2/2 + (F dt)^3/6 and Qd from the same series of van Loan's
    integral  Qd = int_0^dt e^{F s} G Q G^T e^{F^T s} ds:
        Qd = W dt + (F W + W F^T) dt^2/2 + (F^2 W + 2 F W F^T + W F^T^2) dt^3/6,  W = G Q G^T
    With |F dt| ~ 0.3 at the filter's 0.1 s epochs the truncation is < 1e-3 relative;
    tests compare it with the exact van Loan exponential.
    """
    n = F.shape[0]
    A = F * dt
    A2 = A @ A
    Phi = np.eye(n) + A + A2 / 2 + A2 @ A / 6
    W = (G * np.diag(Q)) @ G.T if _is_diagonal(Q) else G @ Q @ G.T
    FW = F @ W
    FWFt = FW @ F.T
    F2W = F @ FW
    Qd = W * dt + (FW + FW.T) * (dt**2 / 2) + (F2W + F2W.T + 2 * FWFt) * (dt**3 / 6)
    return Phi, Qd


def _is_diagonal(Q):
    return not np.any(Q - np.diag(np.diag(Q)))


def van_loan(F, G, Q, dt):
    """(Phi, Qd) over dt by van Loan's block exponential (reference for tests and tools)."""
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F
    M[:n, n:] = G @ Q @ G.T
    M[n:, n:] = F.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def expm(M):
    """Matrix exponential by scaling and squaring of a Taylor series (to round-off)."""
    norm = np.abs(M).sum(1).max()
    k = max(0, int(np.ceil(np.log2(norm / 0.25))) if norm > 0 else 0)
    X = M / 2**k
    E = np.eye(len(M))
    term = np.eye(len(M))
    for i in range(1, 20):
        term = term @ X / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


def predict(P, Phi, Qd):
    """Covariance propagation P <- Phi P Phi^T + Qd."""
    return Phi @ P @ Phi.T + Qd


@dataclass(frozen=True)
class Update:
    """Result of one measurement update."""
    dx: np.ndarray      # state correction
    P: np.ndarray       # updated covariance
    nu: np.ndarray      # innovation z - H x
    S: np.ndarray       # innovation covariance H P H^T + R
    nis: float          # nu^T S^-1 nu, chi^2 with len(nu) dof when consistent


def innovation(x, P, z, H, R):
    """(nu, S, nis) of a measurement before deciding whether to use it (gating)."""
    nu = z - H @ x
    S = H @ P @ H.T + R
    nis = float(nu @ np.linalg.solve(S, nu)) if len(nu) > 1 else float(nu[0] ** 2 / S[0, 0])
    return nu, S, nis


def update(x, P, z, H, R):
    """Joseph-form update: P = (I - K H) P (I - K H)^T + K R K^T.

    Evaluated expanded, P - K H P - (K H P)^T + K S K^T, which is the same expression
    for any gain K (no optimality assumed) with two fewer n x n products.
    """
    nu, S, nis = innovation(x, P, z, H, R)
    HP = H @ P
    K = np.linalg.solve(S, HP).T if len(nu) > 1 else HP.T / S[0, 0]    # K = P H^T S^-1
    KHP = K @ HP
    P_new = P - KHP - KHP.T + K @ S @ K.T
    return Update(K @ nu, 0.5 * (P_new + P_new.T), nu, S, nis)
