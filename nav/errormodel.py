"""The INS error model of eq. (8)-(28): error state, F, G and the continuous noise Q.

x = [dr, dv, eps, domega, db]  (eq. (8)); dr = (dlat, dlon, dh) in (rad, rad, m) as in the
paper, dv in m/s (NED), eps in rad (n), domega in rad/s (b), db in m/s^2 (one per sensor).
The paper's expanded matrices (10), (15), (16), (19), (20) are written here in their compact
vector form, which is algebraically the same and shorter to check; the finite-difference
test in tests/ checks every block against the mechanisation.
"""
import math

import numpy as np

from . import earth
from .rotation import skew

DR = slice(0, 3)
DV = slice(3, 6)
EPS = slice(6, 9)
DW = slice(9, 12)
DB = slice(12, None)      # one lumped bias per accelerometer: 6 for the cube -> 18 states


def n_states(n_sensors):
    return 12 + n_sensors


def system_matrix(array, lat, h, v_n, C_nb, f_n, omega_ib_b):
    """F of eq. (26) for the current navigation state.

    Built from scalars and 3x3 literals: it runs every filter epoch and numpy's per-call
    overhead, not arithmetic, is its cost.
    """
    n = n_states(array.size)
    F = np.zeros((n, n))
    R_N, R_M = earth.radii(lat)
    rn, rm = R_N + h, R_M + h
    s, c = math.sin(lat), math.cos(lat)
    t = s / c
    vn, ve, vd = v_n
    we = earth.OMEGA_E
    # the radii's own latitude derivatives (small; kept so F is the exact Jacobian)
    dRN = R_N * earth.E2 * s * c / (1 - earth.E2 * s * s)
    dRM = 3 * R_M * earth.E2 * s * c / (1 - earth.E2 * s * s)
    # omega_ie, omega_en (eq. (6)) and their partials w.r.t. (lat, lon, h) and v_n
    w_ie = (we * c, 0.0, -we * s)
    w_en = (ve / rn, -vn / rm, -ve * t / rn)
    dwie_dr = np.array([[-we * s, 0, 0], [0, 0, 0], [-we * c, 0, 0]])
    dwen_dr = np.array([[-ve * dRN / rn**2, 0, -ve / rn**2],
                        [vn * dRM / rm**2, 0, vn / rm**2],
                        [-ve / (c * c * rn) + ve * t * dRN / rn**2, 0, ve * t / rn**2]])
    dwen_dv = np.array([[0, 1 / rn, 0], [-1 / rm, 0, 0], [0, -t / rn, 0]])
    V = skew(v_n)
    # eq. (9)-(11): F_rr, F_rv (lat' = vN/(R_M+h), lon' = vE/((R_N+h) cos lat), h' = -vD)
    F[DR, DR] = [[-vn * dRM / rm**2, 0, -vn / rm**2],
                 [ve * t / (rn * c) - ve * dRN / (rn**2 * c), 0, -ve / (rn**2 * c)],
                 [0, 0, 0]]
    F[0, 3], F[1, 4], F[2, 5] = 1 / rm, 1 / (rn * c), -1.0
    # eq. (14)-(16): F_vr, F_vv from v' = C f - (2 w_ie + w_en) x v + g
    F[DV, DR] = V @ (2 * dwie_dr + dwen_dr)
    dg_dlat, dg_dh = earth.dgravity_down(lat, h)
    F[5, 0] += dg_dlat
    F[5, 2] += dg_dh
    F[DV, DV] = V @ dwen_dv - skew((2 * w_ie[0] + w_en[0], w_en[1], 2 * w_ie[2] + w_en[2]))
    # eq. (14), (17): f^n x E^n
    F[DV, EPS] = skew(f_n)
    # eq. (22), (24): C L Omega, generalised to any array as C d(K_f m(w))/dw
    F[DV, DW] = C_nb @ array.dK_f(omega_ib_b)
    # eq. (22)-(23): -C P_f (the cube: -C J2 / (2 sqrt 2))
    F[DV, DB] = -C_nb @ array.P_f
    # eq. (18)-(20): F_er, F_ev, -(w_in x), -C
    F[EPS, DR] = dwie_dr + dwen_dr
    F[EPS, DV] = dwen_dv
    F[EPS, EPS] = -skew((w_ie[0] + w_en[0], w_en[1], w_ie[2] + w_en[2]))
    F[EPS, DW] = -C_nb
    # eq. (21): -P_w (the cube: -J1 / (2 sqrt 2 L)); general arrays add the centripetal leak
    F[DW, DW] = array.dK_w(omega_ib_b)
    F[DW, DB] = -array.P_w
    # eq. (23): db' = wb, a random walk: its row stays zero
    return F


def noise_matrix(array, C_nb):
    """G of eq. (27): w = [wa (m sensor noises), wb (m bias walks)] (eq. (28))."""
    m = array.size
    G = np.zeros((n_states(m), 2 * m))
    G[DV, :m] = C_nb @ array.P_f
    G[DW, :m] = array.P_w
    G[DB, m:] = np.eye(m)
    return G


def noise_psd(array, accel_noise_psd, bias_walk_psd):
    """Q, the (two-sided) spectral density of w: (m/s^2)^2/Hz for wa, (m/s^2)^2/s for wb."""
    m = array.size
    return np.diag(np.r_[np.full(m, accel_noise_psd), np.full(m, bias_walk_psd)])
