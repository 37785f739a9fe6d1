"""The analytic F (eq. (26)) and the measurement H against finite differences.

The reference is an independent continuous-time mechanisation written here, perturbed
by an error x (estimated minus true, C_hat = exp(-[eps x]) C) around a maneuvering state.
"""
import numpy as np
import pytest

from bench.records import GPS_DTYPE
from nav import earth, kalman, measurements
from nav.accel_array import cube
from nav.errormodel import noise_matrix, system_matrix
from nav.rotation import mat_from_euler, mat_from_quat, quat_from_rotvec, skew
from nav.states import DB, DR, DV, DW, EPS, n_states

ARRAY = cube(0.1)
N = n_states(ARRAY.size)
# Central-difference step per state, each fit for its column. Truncation is ~ step^2 / 6
# times the third derivative, relative to the entry: latitude and attitude enter through
# trigonometric functions (relative step^2 / 6: 2e-11 and 1.7e-9), height through
# 1 / (R + h) (relative (1 m / R)^2 ~ 1e-14); the error rate is at most quadratic in the
# velocity, rate and bias errors, where central differences have no truncation. Rounding is
# ~ eps x (size of the rate) / step, so the steps are as large as truncation allows.
STEP = np.zeros(N)
STEP[DR] = 1e-5, 1e-5, 1.0          # rad (~60 m), rad, m
STEP[DV] = 1e-2                     # m/s
STEP[EPS] = 1e-4                    # rad
STEP[DW] = 1e-3                     # rad/s
STEP[DB] = 1e-3                     # m/s^2
RTOL = 1e-8                         # > 5x the largest truncation (attitude, 1.7e-9)
# rounding: each of the two evaluations of a rate rounds it by a few tens of operations'
# eps (times the size of the terms it is summed from); x 100 for that count
ROUNDING = 100 * np.finfo(float).eps


def fd_tolerance(exact, sizes):
    """Per-entry bound |analytic - finite difference| for rows of the given term sizes."""
    return RTOL * np.abs(exact) + ROUNDING * sizes[:, None] / STEP[None, :]


def nominal():
    rng = np.random.default_rng(7)
    C = mat_from_euler(np.radians(25), np.radians(6), np.radians(40))
    w = np.array([0.3, 0.1, -0.2])
    f_b = np.array([0.8, 1.1, -11.2])
    wd = np.array([0.5, -0.2, 0.1])
    b = rng.normal(0, 0.2, 6)
    A = ARRAY.measure(f_b, wd, w) + b          # raw outputs carry the (estimated) bias
    return dict(lat=0.6, lon=-1.2, h=1500.0, v=np.array([50.0, 30.0, -5.0]), C=C, w=w, b=b), A


def derivative(s, A):
    """Continuous mechanisation: rates of (lat, lon, h), v_n, C_nb, omega, b."""
    lat, h, v, C, w = s['lat'], s['h'], s['v'], s['C'], s['w']
    R_N, R_M = earth.radii(lat)
    Ac = A - s['b']
    f_b, wd = ARRAY.solve(Ac, w)
    w_ie = earth.omega_ie_n(lat)
    w_en = earth.omega_en_n(lat, h, v)
    g = np.array([0, 0, earth.gravity_down(lat, h)])
    return dict(lat=v[0] / (R_M + h), lon=v[1] / ((R_N + h) * np.cos(lat)), h=-v[2],
                v=C @ f_b - np.cross(2 * w_ie + w_en, v) + g,
                C=C @ skew(w) - skew(w_ie + w_en) @ C, w=wd, b=np.zeros(6))


def perturb(s, x):
    lat, lon, h = s['lat'] + x[DR][0], s['lon'] + x[DR][1], s['h'] + x[DR][2]
    return dict(lat=lat, lon=lon, h=h, v=s['v'] + x[DV],
                C=mat_from_quat(quat_from_rotvec(-x[EPS])) @ s['C'], w=s['w'] + x[DW],
                b=s['b'] + x[DB])


def error_rate(s, x, A):
    """d/dt of the error state for an error x at the nominal s."""
    t, e = derivative(s, A), derivative(perturb(s, x), A)
    hat = perturb(s, x)
    # D = C_hat C^T = exp(-[eps x]);  eps' = -vee(D') to first order in eps
    Ddot = e['C'] @ s['C'].T + hat['C'] @ t['C'].T
    eps_dot = -0.5 * np.array([Ddot[2, 1] - Ddot[1, 2], Ddot[0, 2] - Ddot[2, 0],
                               Ddot[1, 0] - Ddot[0, 1]])
    return np.r_[e['lat'] - t['lat'], e['lon'] - t['lon'], e['h'] - t['h'], e['v'] - t['v'],
                 eps_dot, e['w'] - t['w'], e['b'] - t['b']]


def rate_sizes(s, A):
    """Per row of the error rate, the size of the terms it is summed from (what rounding
    is relative to)."""
    d = derivative(s, A)
    f_b = ARRAY.solve(A - s['b'], s['w'])[0]
    w_in = earth.omega_ie_n(s['lat']) + earth.omega_en_n(s['lat'], s['h'], s['v'])
    M = np.zeros(N)
    M[DR] = np.abs([d['lat'], d['lon'], d['h']])
    M[DV] = np.linalg.norm(f_b) + earth.gravity_down(s['lat'], s['h'])     # C f + g, eq. (6)
    M[EPS] = np.linalg.norm(s['w']) + np.linalg.norm(w_in)                # C [w x] - [w_in x] C
    M[DW] = np.abs(ARRAY.P_w).sum(1).max() * np.abs(A - s['b']).max()     # P_w (A - b), eq. (1)
    return M                                                              # b' = 0: exact


def test_F_matches_finite_differences():
    s, A = nominal()
    f_n = s['C'] @ ARRAY.solve(A - s['b'], s['w'])[0]
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], f_n, s['w'])
    F_fd = np.zeros_like(F)
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = STEP[j]
        F_fd[:, j] = (error_rate(s, dx, A) - error_rate(s, -dx, A)) / (2 * dx[j])
    tol = fd_tolerance(F, rate_sizes(s, A))
    # every entry is checked to its own resolution: each nonzero one is >= 40x its rounding
    # bound, the small ones too (the radii's latitude derivatives ~1e-7, the Earth rate's
    # and gravity's latitude gradients 4e-5 .. 5e-2, the height column 1e-12 .. 3e-6), so a
    # sign slip (an error of twice the entry) fails; only the cube's analytic zeros of
    # F[DW, DW] (round-off, ~1e-17) are below it
    bad = np.abs(F - F_fd) > tol
    assert not bad.any(), [(i, j, F[i, j], F_fd[i, j]) for i, j in zip(*np.nonzero(bad))]


def test_G_maps_sensor_noise_like_the_mechanisation():
    # G[:, wa] is minus the F columns of db (eq. (21)-(23): dA = -db + wa)
    s, A = nominal()
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], np.zeros(3), s['w'])
    G = noise_matrix(ARRAY, s['C'])
    assert np.allclose(G[:, :6], -F[:, DB], atol=1e-15)
    assert np.allclose(G[DB, 6:], np.eye(6))


# the GF-INS's rate estimate is its rate state: domega = x[DW]
H_OMEGA = np.zeros((3, N))
H_OMEGA[:, DW] = np.eye(3)


def fd_H(h_fun, s, n_rows):
    H = np.zeros((n_rows, N))
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = STEP[j]
        H[:, j] = (h_fun(perturb(s, dx)) - h_fun(perturb(s, -dx))) / (2 * dx[j])
    return H


@pytest.mark.parametrize("which", ["lateral", "zero_rate", "zero_velocity", "gps"])
def test_H_matches_finite_differences(which):
    s, _ = nominal()
    fix = np.zeros((), GPS_DTYPE)
    fix['lat_rad'], fix['lon_rad'], fix['h_m'], fix['v_n'] = 0.6, -1.2, 1490.0, [49, 31, -4]
    fix['sigma_lat_rad'] = fix['sigma_lon_rad'] = 5e-6
    fix['sigma_h_m'], fix['sigma_v_mps'] = 30.0, 0.1
    speed = np.linalg.norm(s['v'])
    # each model, and the size of what it takes differences of (what rounding is relative to)
    models = {
        "lateral": (lambda q: measurements.lateral_velocity(q['v'], q['C'], 1.0, N), speed),
        "zero_rate": (lambda q: measurements.zero_rate(q['w'], H_OMEGA, q['C'], q['lat'], 1e-3, N),
                      np.linalg.norm(s['w']) + earth.OMEGA_E),
        "zero_velocity": (lambda q: measurements.zero_velocity(q['v'], 0.01, N), speed),
        "gps": (lambda q: measurements.gps((q['lat'], q['lon'], q['h'], q['v']), fix, N),
                s['h']),                                    # the largest of lat, lon, h, v
    }
    model, size = models[which]
    z, H, R = model(s)
    H_fd = fd_H(lambda q: model(q)[0], s, len(z))
    if which == "zero_rate":
        # the model leaves out omega_ie's latitude dependence: C_bn d(omega_ie)/dlat, of
        # norm omega_e exactly; at the GPS position sigma (5e-6 rad) that is 4e-10 rad/s,
        # 2e-6 of the zero-rate sigma (0.01 deg/s)
        assert np.linalg.norm(H_fd[:, DR][:, 0]) == pytest.approx(earth.OMEGA_E, rel=1e-6)
        H_fd[:, DR][:, 0] = 0.0
    # z is at most bilinear in the errors but for attitude (exp) and latitude (trig): the
    # truncation RTOL allows; every nonzero H entry is >= 3e4 x its rounding bound
    bad = np.abs(H - H_fd) > fd_tolerance(H, np.full(len(z), size))
    assert not bad.any(), [(i, j, H[i, j], H_fd[i, j]) for i, j in zip(*np.nonzero(bad))]
    assert R.shape == (len(z), len(z)) and np.all(np.linalg.eigvalsh(R) > 0)


def van_loan(F, G, Q, dt):
    """(Phi, Qd) over dt by van Loan's block exponential: the reference discretise is held to."""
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


def test_discretisation_matches_van_loan():
    s, A = nominal()
    f_n = s['C'] @ ARRAY.solve(A - s['b'], s['w'])[0]
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], f_n, s['w'])
    G = noise_matrix(ARRAY, s['C'])
    Q = np.diag(np.r_[[1e-5] * 6, [1e-8] * 6])
    Phi, Qd = kalman.discretise(F, G, Q, 0.1)
    Phi_x, Qd_x = van_loan(F, G, Q, 0.1)
    # third-order series: the first neglected term is (F dt)^4 / 24; with |F dt| ~ 0.4 here
    # (largest block ~ |f| dt = 1.1 times the unit scalings) that bounds the error at ~1e-3
    def rel(a, b):
        return np.abs(a - b).max() / np.abs(b).max()
    assert rel(Phi, Phi_x) < 2e-3
    assert rel(Qd, Qd_x) < 2e-3
    # and the exponential is exact where the series terminates: a nilpotent chain
    Fn = np.diag([1.0, 2.0, 3.0], 1)
    assert np.allclose(expm(Fn), np.eye(4) + Fn + Fn @ Fn / 2 + Fn @ Fn @ Fn / 6, atol=1e-14)
