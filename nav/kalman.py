"""Generic linear Kalman algebra: discretisation, prediction, Joseph-form update.

Knows nothing about navigation: states, measurements and noises are plain arrays.
Letters: F (continuous system), G (noise input), Q (noise spectral density), Phi and Qd
(their discrete equivalents over dt), H, R (measurement), P (covariance), K (gain),
nu (innovation), S (its covariance).

discretise, predict, update (through propagate, with embed; gated_update) run every
filter epoch and are compiled
with numba: at tens of states numpy's per-call overhead, not arithmetic, was their cost.
"""
import numpy as np
from numba import njit

from .jit import matmul


@njit(cache=True)
def discretise(F, G, Q, dt):
    """(Phi, Qd) over dt, to third order in F dt.

    Phi = I + F dt + (F dt)^2/2 + (F dt)^3/6 and Qd from the same series of van Loan's
    integral  Qd = int_0^dt e^{F s} G Q G^T e^{F^T s} ds:
        Qd = W dt + (F W + W F^T) dt^2/2 + (F^2 W + 2 F W F^T + W F^T^2) dt^3/6,  W = G Q G^T
    With |F dt| ~ 0.3 at the filter's 0.1 s epochs the truncation is < 1e-3 relative;
    tests compare it with van Loan's exact block exponential.
    """
    A = F * dt
    A2 = matmul(A, A)
    # A^3 as A A^2: every product has the sparse A on the left (jit.matmul)
    Phi = np.eye(F.shape[0]) + A + A2 / 2 + matmul(A, A2) / 6
    W = matmul(matmul(G, Q), G.T)
    # with B = A W and S = B + B^T the series is Qd = (W + S/2 + (A S + (A S)^T)/6) dt,
    # as A W A^T = A B^T is symmetric: two products instead of four
    B = matmul(A, W)
    S = B + B.T
    AS = matmul(A, S)
    Qd = (W + S / 2 + (AS + AS.T) / 6) * dt
    return Phi, Qd


@njit(cache=True)
def predict(P, Phi, Qd):
    """Covariance propagation P <- Phi P Phi^T + Qd (P and Qd symmetric)."""
    X = matmul(Phi, P)
    n = len(P)
    P_new = np.empty((n, n))
    # (Phi X^T)_ij = Phi_i . X_j: the upper triangle, mirrored
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(n):
                s += Phi[i, k] * X[j, k]
            P_new[i, j] = P_new[j, i] = s + Qd[i, j]
    return P_new


@njit(cache=True)
def embed(Phi_model, coupled, gain, n):
    """Phi over n states: a model's first (Phi_model over its k states), then n - k
    constants, the j-th of which steps model state coupled[j] by gain[j] times itself at
    the step's start: Phi (I + E), E[coupled[j], k + j] = gain[j], so column k + j of Phi
    is gain[j] times Phi_model's column coupled[j], and 1 on the diagonal. (The constants
    take no noise: over n states Qd is the model's, padded with zeros.)"""
    k = Phi_model.shape[0]
    Phi = np.zeros((n, n))
    for i in range(k):
        for j in range(k):
            Phi[i, j] = Phi_model[i, j]
        for j in range(n - k):
            Phi[i, k + j] = Phi_model[i, coupled[j]] * gain[j]
    for j in range(k, n):
        Phi[j, j] = 1.0
    return Phi


@njit(cache=True)
def propagate(P, F, G, Q, dt, coupled, gain):
    """(P after dt, its Phi): discretise F, G, Q over dt for P's first k states (F's), the
    n - k after them constants as embed appends them (coupled, gain), and predict, by
    blocks: with Phi = [[A, A E], [0, I]] (E[coupled[j], j] = gain[j]),
        P'_mm = A (P_mm + E P_sm + P_ms E^T + E P_ss E^T) A^T + Qd,
        P'_ms = A (P_ms + E P_ss),  P'_ss = P_ss,
    the cost of the k-state prediction plus A times a k x (n - k) block, not an n-state one
    ((24 / 18)^3 = 2.4x its arithmetic). One compiled call for an epoch's propagation."""
    A, Qd = discretise(F, G, Q, dt)
    k, n = A.shape[0], P.shape[0]
    M = P[:k, :k].copy()
    N = P[:k, k:].copy()
    for j in range(n - k):
        c, g = coupled[j], gain[j]
        if g == 0.0:
            continue
        for a in range(k):
            M[c, a] += g * P[k + j, a]
            M[a, c] += g * P[a, k + j]
        for i in range(n - k):
            gi = gain[i]
            if gi != 0.0:
                M[c, coupled[i]] += g * gi * P[k + j, k + i]
            N[c, i] += g * P[k + j, k + i]
    out = np.empty((n, n))
    out[:k, :k] = predict(M, A, Qd)
    AN = matmul(A, N)
    out[:k, k:] = AN
    out[k:, :k] = AN.T
    out[k:, k:] = P[k:, k:]
    return out, embed(A, coupled, gain, n)


@njit(cache=True)
def gated_update(x, P, z, H, R, gate):
    """(x, P, taken) after a one-row measurement (z, H, R) if its NIS is at most gate (the
    Joseph update), else (x, P, False) unchanged."""
    if row_nis(x, P, z, H, R) > gate:
        return x, P, False
    x, P = update(x, P, z, H, R)
    return x, P, True


@njit(cache=True)
def row_nis(x, P, z, H, R):
    """The NIS of a one-row measurement (z, H, R): nu^2 / (h P h^T + r), nu = z - h x."""
    h = H[0]
    n = len(x)
    nu = z[0]
    S = R[0, 0]
    for a in range(n):
        if h[a] != 0.0:
            nu -= h[a] * x[a]
            for b in range(n):
                if h[b] != 0.0:
                    S += h[a] * P[a, b] * h[b]
    return nu * nu / S


def innovation(x, P, z, H, R):
    """(nu, S, nis) of a measurement before deciding whether to use it (gating)."""
    nu = z - H @ x
    S = H @ P @ H.T + R
    nis = float(nu @ np.linalg.solve(S, nu)) if len(nu) > 1 else float(nu[0] ** 2 / S[0, 0])
    return nu, S, nis


@njit(cache=True)
def update(x, P, z, H, R):
    """Joseph-form update with a measurement z = H x + v, v ~ N(0, R), R diagonal: (x, P).

    Independent rows are applied one after the other (sequential processing: the same
    posterior as all rows at once, without inverting S), so for each row h (variance r)
    S = h P h^T + r is a scalar and K = P h^T / S. Each row's Joseph form
    P = (I - K h) P (I - K h)^T + K r K^T is evaluated expanded, P - K hP - (K hP)^T + K S K^T,
    which is the same expression for any gain K (no optimality assumed).
    """
    n, m = len(x), len(z)
    for i in range(m):
        for j in range(m):
            if i != j and R[i, j] != 0.0:
                raise ValueError("kalman.update: R must be diagonal (independent rows)")
    x = x.copy()
    P = P.copy()
    hP = np.empty(n)
    for i in range(m):
        h = H[i]
        hP[:] = 0.0
        for k in range(n):
            if h[k] != 0.0:
                hP += h[k] * P[k]
        S = R[i, i]
        nu = z[i]
        for k in range(n):
            S += hP[k] * h[k]
            nu -= h[k] * x[k]
        K = hP / S
        x += K * nu
        for a in range(n):
            for b in range(a, n):
                P[a, b] = P[a, b] - K[a] * hP[b] - hP[a] * K[b] + K[a] * S * K[b]
                P[b, a] = P[a, b]
    return x, P
