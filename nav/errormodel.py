"""The INS error models: error state, F, G and the continuous noise Q of both INSs.

GF-INS, eq. (8)-(28): x = [dr, dv, eps, domega, db] (eq. (8)); dr = (dlat, dlon, dh) in
(rad, rad, m) as in the paper, dv in m/s (NED), eps in rad (n), domega in rad/s (b), db in
m/s^2 (one per sensor). The paper's expanded matrices (10), (15), (16), (19), (20) are
written here in their compact vector form, which is algebraically the same and shorter to
check. Gyro INS (nav.gyro_ins): x = [dr, dv, eps, dbg, dba] (15 states), the navigation
blocks the same (navigation_blocks: they depend on the IMU only through f_n), the sensor
blocks those of the textbook 15-state model (Groves 2013, section 14.2.4; Titterton &
Weston 2004, ch. 12, each in its own sign conventions). Both noise vectors are
w = [white noise of each IMU output, random walk of each bias], in sample-row order.
The finite-difference tests in tests/nav check every block against the mechanisations.
"""
import math

import numpy as np
from numba import njit

from . import earth, jit
from .gyro_imu import ACCEL, GYRO, SIZE
from .jit import matmul
from .measurements import gm_white_sigma
from .states import DB, DB_ROW, DBA, DBG, DR, DV, DW, EPS, GYRO_INS_STATES, NAV


@njit(cache=True)
def quad_jacobian(K, w):
    """Jacobian of K @ m(w) with respect to w (3, 3): for K_f, the paper's L * Omega of
    eq. (22), (24) for the cube."""
    wx, wy, wz = w[0], w[1], w[2]
    dm = np.array(((2 * wx, 0.0, 0.0), (0.0, 2 * wy, 0.0), (0.0, 0.0, 2 * wz),
                   (0.0, wz, wy), (wz, 0.0, wx), (wy, wx, 0.0)))
    return matmul(K, dm)


def system_matrix(array, lat, h, v_n, C_nb, f_n, omega_ib_b):
    """F of eq. (26) for the current navigation state."""
    return _system_matrix(array.P_f, array.P_w, array.K_f, array.K_w, float(lat), float(h),
                          np.asarray(v_n, float), np.asarray(C_nb, float),
                          np.asarray(f_n, float), np.asarray(omega_ib_b, float))


@njit(cache=True)
def _system_matrix(P_f, P_w, K_f, K_w, lat, h, v_n, C_nb, f_n, omega_ib_b):
    # compiled: F runs every filter epoch, and in numpy per-call overhead on its 3 x 3
    # blocks, not arithmetic, was its cost; the accelerometer array comes as its matrices
    n = jit.n_states(P_f.shape[1])
    F = np.zeros((n, n))
    navigation_blocks(F, lat, h, v_n, f_n)
    # eq. (22), (24): C L Omega, generalised to any array as C d(K_f m(w))/dw
    F[DV, DW] = matmul(C_nb, quad_jacobian(K_f, omega_ib_b))
    # eq. (22)-(23): -C P_f (the cube: -C J2 / (2 sqrt 2))
    F[DV, DB] = -matmul(C_nb, P_f)
    # eq. (18): -C
    F[EPS, DW] = -C_nb
    # eq. (21): -P_w (the cube: -J1 / (2 sqrt 2 L)); general arrays add the centripetal leak
    F[DW, DW] = quad_jacobian(K_w, omega_ib_b)
    F[DW, DB] = -P_w
    # eq. (23): db' = wb, a random walk: its row stays zero
    return F


@njit(cache=True)
def navigation_blocks(F, lat, h, v_n, f_n):
    """F's rows and columns of dr, dv, eps (eq. (9)-(20) but the sensor columns), in
    place: what position, velocity and attitude errors do to each other, the same for any
    IMU (it enters through the specific force f_n only)."""
    R_N, R_M = jit.radii(lat)
    rn, rm = R_N + h, R_M + h
    s, c = math.sin(lat), math.cos(lat)
    t = s / c
    vn, ve = v_n[0], v_n[1]
    we = earth.OMEGA_E
    # the radii's own latitude derivatives (small; kept so F is the exact Jacobian)
    dRN = R_N * earth.E2 * s * c / (1 - earth.E2 * s * s)
    dRM = 3 * R_M * earth.E2 * s * c / (1 - earth.E2 * s * s)
    # omega_ie, omega_en (eq. (6)) and their partials w.r.t. (lat, lon, h) and v_n
    w_ie = (we * c, 0.0, -we * s)
    w_en = (ve / rn, -vn / rm, -ve * t / rn)
    # (3 x 3 literals as tuples: numba keeps those in registers, nested lists on the heap)
    dwie_dr = np.array(((-we * s, 0.0, 0.0), (0.0, 0.0, 0.0), (-we * c, 0.0, 0.0)))
    dwen_dr = np.array(((-ve * dRN / rn**2, 0.0, -ve / rn**2),
                        (vn * dRM / rm**2, 0.0, vn / rm**2),
                        (-ve / (c * c * rn) + ve * t * dRN / rn**2, 0.0, ve * t / rn**2)))
    dwen_dv = np.array(((0.0, 1 / rn, 0.0), (-1 / rm, 0.0, 0.0), (0.0, -t / rn, 0.0)))
    V = jit.skew(v_n)
    # eq. (9)-(11): F_rr, F_rv (lat' = vN/(R_M+h), lon' = vE/((R_N+h) cos lat), h' = -vD)
    F[DR, DR] = np.array(((-vn * dRM / rm**2, 0.0, -vn / rm**2),
                          (ve * t / (rn * c) - ve * dRN / (rn**2 * c), 0.0, -ve / (rn**2 * c)),
                          (0.0, 0.0, 0.0)))
    F[DR, DV] = np.diag(np.array((1 / rm, 1 / (rn * c), -1.0)))
    # eq. (14)-(16): F_vr, F_vv from v' = C f - (2 w_ie + w_en) x v + g
    F[DV, DR] = matmul(V, 2 * dwie_dr + dwen_dr)
    dg_dlat, dg_dh = jit.dgravity_down(lat, h)
    F[DV, DR][2, 0] += dg_dlat          # g is along down: the (vD; lat, h) entries
    F[DV, DR][2, 2] += dg_dh
    F[DV, DV] = matmul(V, dwen_dv) - jit.skew((2 * w_ie[0] + w_en[0], w_en[1],
                                               2 * w_ie[2] + w_en[2]))
    # eq. (14), (17): f^n x E^n
    F[DV, EPS] = jit.skew(f_n)
    # eq. (18)-(20): F_er, F_ev, -(w_in x)
    F[EPS, DR] = dwie_dr + dwen_dr
    F[EPS, DV] = dwen_dv
    F[EPS, EPS] = -jit.skew((w_ie[0] + w_en[0], w_en[1], w_ie[2] + w_en[2]))


@njit(cache=True)
def turn_tilt(P, angle):
    """The covariance P (in place) after a feedback that turned the INS's heading by angle
    (rad, about D): the reset's Jacobian of the attitude error the nav package defines (the
    tilt, then the heading). With C_nb = R(psi e_D) R(eps_t) C_nb_hat, correcting by (x_t,
    x_psi) leaves the tilt error R(x_psi e_D) (eps_t - x_t): it turns with the heading, so
    its rows and columns of P turn by angle about D. Without it a tilt tied to the biases
    no longer cancels their specific force in the model after a heading correction (the
    model maps the biases through the turned C_nb_hat), and the velocity updates take the
    difference for information on the tie (parked: a tilt 3x too confident after 60 s with
    tactical gyros, whose heading the Earth rate corrects)."""
    if angle == 0.0:
        return
    c, s = math.cos(angle), math.sin(angle)
    i, j = EPS.start, EPS.start + 1
    for k in range(P.shape[0]):
        a, b = P[i, k], P[j, k]
        P[i, k], P[j, k] = c * a - s * b, s * a + c * b
    for k in range(P.shape[0]):
        a, b = P[k, i], P[k, j]
        P[k, i], P[k, j] = c * a - s * b, s * a + c * b
    # the two passes round (i, j) and (j, i) apart: P stays symmetric to the bit
    P[i, j] = P[j, i] = 0.5 * (P[i, j] + P[j, i])


@njit(cache=True)
def add_second_order_noise(P, spread, rate, dt, T):
    """P's velocity block (in place) plus the second-order part's spread (3, 3;
    second_order_terms) as the noise of an epoch dt. That part is a quadratic form in the
    errors, the tilt's mostly: its correlation is the square of the tilt error's, integral
    time scale tau / 2, with tau the tilt's correlation time, 1 / w_n of the loop GPS holds
    it in against the rate error (rate: the first of its three states), sigma_tilt /
    sigma_rate from P. Over the fix interval T the velocity takes what a Gauss-Markov error
    of that time scale gives (nav.measurements.gm_white_sigma: T >> tau, its white
    equivalent 2 spread tau / 2; T << tau, a bias's, spread T)."""
    e = EPS.start
    rate_var = (P[rate, rate] + P[rate + 1, rate + 1] + P[rate + 2, rate + 2]) / 3
    if rate_var <= 0.0:
        return
    tau = math.sqrt((P[e, e] + P[e + 1, e + 1]) / 2 / rate_var)
    q = gm_white_sigma(1.0, max(tau / 2, dt), dt, T) ** 2 * dt
    for a in range(3):
        for b in range(3):
            P[DV.start + a, DV.start + b] += q * spread[a, b]


@njit(cache=True)
def reset(P, scale, x, k, turn):
    """The engine's reset after a feedback of x, in place: its states from k on (the
    scale-factor errors) come off the estimates scale, and, if turn, P takes the reset's
    Jacobian of the heading correction (turn_tilt). One compiled call: it runs every epoch."""
    for j in range(len(scale)):
        scale[j] -= x[k + j]
    if turn:
        turn_tilt(P, x[EPS.stop - 1])


def second_order_terms(P, F, f_n):
    """(mean (3,), covariance (3, 3)) of the true specific force in n beyond the INS's and
    beyond the first-order model, given the errors x ~ N(0, P) (m/s^2): the Gaussian
    second-order filter's terms. F is a model's error-state F (P may hold more states: the
    engine's appended ones, not the model's sensors), the navigation error first, its
    sensor errors after. About the estimate the truth is C_nb = R(psi e_D) R(eps_t) C_nb_hat
    (the nav package's attitude error: the tilt eps_t, then the heading psi; as a rotation
    vector eps, exp([eps x]) and the product differ by [(psi e_D x eps_t) x] / 2 at second
    order) and f_b = f_b_hat - df_b, so with w = C_nb_hat df_b the sensors' specific-force
    error in n (w = F[DV, sensors] x)
        f_n = f_n_hat + eps x f_n_hat - w + [eps x]^2 f_n_hat / 2
              + (psi e_D x eps_t) x f_n_hat / 2 - eps x w + ...
    Each component of the second-order part is a quadratic form x^T B_i x, of mean
    tr(B_i P) and covariances 2 tr(B_i P B_j P) (Gaussian x). The mean, with [eps x]^2 =
    eps eps^T - |eps|^2 I: (P_eps - tr(P_eps) I) f_n / 2 + E[psi e_D x eps_t] x f_n / 2
    - E[eps x w]. Level, its first term is g (sigma_N^2 + sigma_E^2) / 2 downwards: the true
    vertical of a tilt uncertain by sigma leans off the INS's, and its specific force has
    less of -g along the INS's vertical; at the GF-INS's ~1.5 deg of tilt sigma that is
    0.7 mg, and without it the vertical velocity, sigma ~0.02 m/s from GPS, ran 0.05-0.15
    m/s off. The spread, g sigma^2 at that tilt (7 mm/s^2), is what the velocity sees of
    the tilt error beyond the linear model (docs/filter.md)."""
    return _second_order_terms(P, F, np.asarray(f_n, float))


@njit(cache=True)
def _second_order_terms(P, F, f_n):
    # compiled: it runs every epoch. The sensor states enter only through w = M s (M =
    # F[DV, sensors]), so over u = (eps, w), 6 states of covariance P6 (P_eps, P_eps M^T,
    # M P_s M^T), each component is u^T B_i u with the docstring's B_i
    e, k = EPS.start, F.shape[0]
    P6 = np.zeros((6, 6))
    for a in range(3):
        for b in range(3):
            P6[a, b] = P[e + a, e + b]
    MP = np.zeros((3, k))                      # M P[sensors, sensors]
    for a in range(3):
        for s in range(NAV.stop, k):
            m = F[DV.start + a, s]
            if m != 0.0:
                for t in range(NAV.stop, k):
                    MP[a, t] += m * P[s, t]
    for a in range(3):
        for b in range(3):
            pew = pww = 0.0
            for s in range(NAV.stop, k):
                pew += P[e + a, s] * F[DV.start + b, s]
                pww += MP[a, s] * F[DV.start + b, s]
            P6[a, 3 + b] = P6[3 + b, a] = pew
            P6[3 + a, 3 + b] = pww
    # (e_D x eps_t) = R eps, R = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]; ((R eps) x f)_i =
    # (T eps)_i, T = -[f x] R
    T = np.array(((f_n[2], 0.0, 0.0), (0.0, f_n[2], 0.0), (-f_n[0], -f_n[1], 0.0)))
    BP = np.empty((3, 6, 6))
    for i in range(3):
        B = np.zeros((6, 6))
        # [eps x]^2 f / 2: (eps (eps.f) - |eps|^2 f)_i / 2
        for a in range(3):
            B[i, a] += 0.25 * f_n[a]
            B[a, i] += 0.25 * f_n[a]
            B[a, a] -= 0.5 * f_n[i]
            # psi (e_D x eps_t) x f / 2 = psi (T eps)_i / 2
            B[2, a] += 0.25 * T[i, a]
            B[a, 2] += 0.25 * T[i, a]
        # -(eps x w)_i = eps^T [e_i x] w: +1 at (j2, j1), -1 at (j1, j2) of [e_i x]
        j1, j2 = (i + 1) % 3, (i + 2) % 3
        B[j2, 3 + j1] += 0.5
        B[3 + j1, j2] += 0.5
        B[j1, 3 + j2] -= 0.5
        B[3 + j2, j1] -= 0.5
        BP[i] = matmul(B, P6)
    mean = np.empty(3)
    cov = np.empty((3, 3))
    for i in range(3):
        mean[i] = BP[i, 0, 0] + BP[i, 1, 1] + BP[i, 2, 2] + BP[i, 3, 3] + BP[i, 4, 4] \
            + BP[i, 5, 5]
        for j in range(i, 3):
            c = 0.0
            for a in range(6):
                for b in range(6):
                    c += BP[i, a, b] * BP[j, b, a]
            cov[i, j] = cov[j, i] = 2.0 * c
    return mean, cov


def noise_matrix(array, C_nb):
    """G of eq. (27): w = [wa (m sensor noises), wb (m bias walks)] (eq. (28))."""
    return _noise_matrix(array.P_f, array.P_w, np.asarray(C_nb, float))


@njit(cache=True)
def _noise_matrix(P_f, P_w, C_nb):
    m = P_f.shape[1]
    G = np.zeros((jit.n_states(m), 2 * m))
    G[DV, :m] = matmul(C_nb, P_f)
    G[DW, :m] = P_w
    G[DB, m:] = np.eye(m)
    return G


def noise_psd(white_psd, walk_psd):
    """Q, the (two-sided) spectral density of w from each output's white-noise PSD (the
    GF-INS's wa: (m/s^2)^2/Hz) and each bias's random-walk PSD (wb: (m/s^2)^2/s)."""
    return np.diag(np.r_[white_psd, walk_psd])


# -- the gyro INS: x = [dr, dv, eps, dbg, dba] --------------------------------------------
# Its IMU measures omega_tilde = omega + bg + wg and f_tilde = f + ba + wa; the INS uses
# omega_hat = omega_tilde - bg_hat, f_hat = f_tilde - ba_hat, so domega = -dbg + wg and
# df = -dba + wa. Into the paper's eq. (14) (dv' = ... + C df) and eq. (18) (eps' = ... -
# C domega) that gives the sensor blocks below; the biases are random walks (their rows
# zero), the scale factors lumped into them as for the GF-INS (nav.filter).

def gyro_system_matrix(lat, h, v_n, C_nb, f_n):
    """F of the gyro INS for the current navigation state."""
    return _gyro_system_matrix(float(lat), float(h), np.asarray(v_n, float),
                               np.asarray(C_nb, float), np.asarray(f_n, float))


@njit(cache=True)
def _gyro_system_matrix(lat, h, v_n, C_nb, f_n):
    F = np.zeros((GYRO_INS_STATES, GYRO_INS_STATES))
    navigation_blocks(F, lat, h, v_n, f_n)
    F[DV, DBA] = -C_nb          # dv' = C df = -C dba
    F[EPS, DBG] = C_nb          # eps' = -C domega = C dbg
    return F


@njit(cache=True)
def gyro_noise_matrix(C_nb):
    """G of the gyro INS: w = [wg, wa (its outputs' white noise), the biases' walks]."""
    G = np.zeros((GYRO_INS_STATES, 2 * SIZE))
    G[EPS, GYRO] = -C_nb
    G[DV, ACCEL] = C_nb
    G[DB_ROW, SIZE:] = np.eye(SIZE)
    return G
