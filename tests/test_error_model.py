"""The analytic F (eq. (26)) and the measurement H against finite differences.

The reference is an independent continuous-time mechanisation written here, perturbed
by an error x (estimated minus true, C_hat = exp(-[eps x]) C) around a maneuvering state.
"""
import numpy as np
import pytest

from nav import earth, kalman, measurements
from nav.accel_array import cube
from nav.errormodel import noise_matrix, system_matrix
from nav.states import DB, DV, DW, EPS, n_states
from nav.rotation import mat_from_euler, skew

ARRAY = cube(0.1)
N = n_states(ARRAY.size)
# state scales: what one unit of error typically is, to compare entries of mixed units
SCALE = np.r_[1e-6, 1e-6, 1.0, 1, 1, 1, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2, [1e-2] * 6]


def expso3(v):
    a = np.linalg.norm(v)
    K = skew(v / a) if a > 0 else np.zeros((3, 3))
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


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
    return dict(lat=s['lat'] + x[0], lon=s['lon'] + x[1], h=s['h'] + x[2], v=s['v'] + x[DV],
                C=expso3(-x[EPS]) @ s['C'], w=s['w'] + x[DW], b=s['b'] + x[DB])


def error_rate(s, x, A):
    """d/dt of the error state for an error x at the nominal s."""
    t, e = derivative(s, A), derivative(perturb(s, x), A)
    hat = perturb(s, x)
    # D = C_hat C^T = exp(-[eps x]);  eps' = -vee(D') to first order in eps
    Ddot = e['C'] @ s['C'].T + hat['C'] @ t['C'].T
    eps_dot = -0.5 * np.array([Ddot[2, 1] - Ddot[1, 2], Ddot[0, 2] - Ddot[2, 0], Ddot[1, 0] - Ddot[0, 1]])
    return np.r_[e['lat'] - t['lat'], e['lon'] - t['lon'], e['h'] - t['h'], e['v'] - t['v'],
                 eps_dot, e['w'] - t['w'], e['b'] - t['b']]


def test_F_matches_finite_differences():
    s, A = nominal()
    f_n = s['C'] @ ARRAY.solve(A - s['b'], s['w'])[0]
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], f_n, s['w'])
    F_fd = np.zeros_like(F)
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = 1e-4 * SCALE[j]
        F_fd[:, j] = (error_rate(s, dx, A) - error_rate(s, -dx, A)) / (2 * dx[j])
    Fs, Fs_fd = F * SCALE / SCALE[:, None], F_fd * SCALE / SCALE[:, None]
    # central differences at 1e-4 of each state's scale: truncation ~1e-8 relative. A sign
    # slip or a missing coupling (Coriolis, transport rate, centripetal L Omega, f x eps)
    # is >= 1e-5 of the largest scaled entry and fails; only the radii's latitude
    # derivatives (~1e-9 here) are too small to be checked this way
    assert np.abs(Fs - Fs_fd).max() < 1e-7 * max(1.0, np.abs(Fs).max()), \
        np.unravel_index(np.abs(Fs - Fs_fd).argmax(), F.shape)


def test_G_maps_sensor_noise_like_the_mechanisation():
    # G[:, wa] is minus the F columns of db (eq. (21)-(23): dA = -db + wa)
    s, A = nominal()
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], np.zeros(3), s['w'])
    G = noise_matrix(ARRAY, s['C'])
    assert np.allclose(G[:, :6], -F[:, DB], atol=1e-15)
    assert np.allclose(G[DB, 6:], np.eye(6))


def fd_H(h_fun, s, n_rows):
    H = np.zeros((n_rows, N))
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = 1e-5 * SCALE[j]
        H[:, j] = (h_fun(perturb(s, dx)) - h_fun(perturb(s, -dx))) / (2 * dx[j])
    return H


@pytest.mark.parametrize("which", ["lateral", "zero_rate", "zero_velocity", "gps"])
def test_H_matches_finite_differences(which):
    s, _ = nominal()
    fix = np.zeros((), [('lat_rad', 'f8'), ('lon_rad', 'f8'), ('h_m', 'f8'), ('v_n', 'f8', 3),
                        ('sigma_lat_rad', 'f8'), ('sigma_lon_rad', 'f8'), ('sigma_h_m', 'f8'),
                        ('sigma_v_mps', 'f8')])
    fix['lat_rad'], fix['lon_rad'], fix['h_m'], fix['v_n'] = 0.6, -1.2, 1490.0, [49, 31, -4]
    fix['sigma_lat_rad'] = fix['sigma_lon_rad'] = 5e-6
    fix['sigma_h_m'], fix['sigma_v_mps'] = 30.0, 0.1
    models = {
        "lateral": lambda q: measurements.lateral_velocity(q['v'], q['C'], 1.0, N),
        "zero_rate": lambda q: measurements.zero_rate(q['w'], q['C'], q['lat'], 1e-3, N),
        "zero_velocity": lambda q: measurements.zero_velocity(q['v'], 0.01, N),
        "gps": lambda q: measurements.gps((q['lat'], q['lon'], q['h'], q['v']), fix, N),
    }
    z, H, R = models[which](s)
    H_fd = fd_H(lambda q: models[which](q)[0], s, len(z))
    # z is linear or bilinear in the errors: central differences are exact to round-off
    assert np.abs((H - H_fd) * SCALE).max() < 1e-8 * max(1.0, np.abs(H * SCALE).max())
    assert R.shape == (len(z), len(z)) and np.all(np.linalg.eigvalsh(R) > 0)


def test_discretisation_matches_van_loan():
    s, A = nominal()
    f_n = s['C'] @ ARRAY.solve(A - s['b'], s['w'])[0]
    F = system_matrix(ARRAY, s['lat'], s['h'], s['v'], s['C'], f_n, s['w'])
    G = noise_matrix(ARRAY, s['C'])
    Q = np.diag(np.r_[[1e-5] * 6, [1e-8] * 6])
    Phi, Qd = kalman.discretise(F, G, Q, 0.1)
    Phi_x, Qd_x = kalman.van_loan(F, G, Q, 0.1)
    # third-order series: the first neglected term is (F dt)^4 / 24; with |F dt| ~ 0.4 here
    # (largest block ~ |f| dt = 1.1 times the unit scalings) that bounds the error at ~1e-3
    rel = lambda a, b: np.abs(a - b).max() / np.abs(b).max()
    assert rel(Phi, Phi_x) < 2e-3
    assert rel(Qd, Qd_x) < 2e-3
    # and the exponential is exact where the series terminates: a nilpotent chain
    Fn = np.diag([1.0, 2.0, 3.0], 1)
    assert np.allclose(kalman.expm(Fn), np.eye(4) + Fn + Fn @ Fn / 2 + Fn @ Fn @ Fn / 6, atol=1e-14)
