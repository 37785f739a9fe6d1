"""Measurement models. Each returns (z, H, R) for the error state of nav.errormodel.

z is always (INS-computed quantity) - (measured quantity), so that z = H x + v with x the
estimated-minus-true error state (eq. (29)). They serve both INSs: what they measure
depends on the navigation error (DR, DV, EPS, the same slices in both layouts), and the
zero-rate measurement takes the INS's rate estimate with its own Jacobian H_omega.
"""
import math

import numpy as np
from numba import njit

from . import earth, jit
from .rotation import skew, wrap_angle
from .states import DR, DV, EPS

# the GPS measurement's rows (eq. (30)): position (lat, lon, h), then NED velocity
GPS_POS, GPS_VEL = slice(0, 3), slice(3, 6)
GPS_SIZE = 6


def gps(state, fix, n):
    """eq. (29)-(32): GPS position (lat, lon, h) and NED velocity, GPS_SIZE rows."""
    lat, lon, h, v_n = state          # the INS solution at the fix's time of validity
    # eq. (30)
    z = np.array([lat - fix['lat_rad'], wrap_angle(lon - fix['lon_rad']), h - fix['h_m'],
                  *(v_n - fix['v_n'])])
    # eq. (31)
    H = np.zeros((GPS_SIZE, n))
    H[GPS_POS, DR] = np.eye(3)
    H[GPS_VEL, DV] = np.eye(3)
    # eq. (32)
    R = np.diag([fix['sigma_lat_rad'] ** 2, fix['sigma_lon_rad'] ** 2, fix['sigma_h_m'] ** 2,
                 *[fix['sigma_v_mps'] ** 2] * 3])
    return z, H, R


@njit(cache=True)
def lateral_velocity(v_n, C_nb, sigma, n):
    """Fixed-wing aiding: the body-y velocity is ~0 (no sideslip), 1 row.

    v_b_hat = C_bn_hat v_hat = C_bn (I + E)(v + dv) = v_b + C_bn dv - C_bn [v x] eps.
    """
    # compiled: it runs every epoch, and numpy's per-call overhead was its cost
    y_n = C_nb[:, 1]                # the body y axis in n: row 1 of C_bn
    z = np.array((y_n[0] * v_n[0] + y_n[1] * v_n[1] + y_n[2] * v_n[2],))
    H = np.zeros((1, n))
    H[0, DV] = y_n
    # -(C_bn [v x])[1] = -y_n^T [v x] = (v x y_n)^T
    H[0, EPS] = np.cross(v_n, y_n)
    return z, H, np.array(((sigma**2,),))


@njit(cache=True)
def lateral_velocity_aiding(v_n, C_nb, P, n, rate, components, dt, averaging):
    """(z, H, R, de-weighted) of the fixed-wing aiding as nav.control.LateralAiding takes
    it: lateral_velocity at the white sigma of the sideslip's components
    (lateral_velocity_sigma), its second-order part taken about its mean and its variance
    added to R (de-weighted: that variance beyond the sideslip's own). One compiled call:
    it runs every epoch."""
    sigma = lateral_velocity_sigma(P, rate, components, dt, averaging)
    z, H, R = lateral_velocity(v_n, C_nb, sigma, n)
    mean, var = lateral_velocity_second_order(v_n, C_nb, P)
    z[0] -= mean
    R[0, 0] += var
    return z, H, R, var > sigma * sigma


@njit(cache=True)
def gm_white_sigma(sigma, tau, dt, T):
    """The sigma of white samples every dt that carry the information a first-order
    Gauss-Markov error (sigma, correlation time tau) sampled every dt gives over a time T:
    the variance of its mean over T is 2 sigma^2 (tau / T) (1 - (tau / T)(1 - e^(-T/tau))),
    that of T / dt white samples sigma_w^2 dt / T. T >> tau: sigma sqrt(2 tau / dt); T = dt
    (<< tau): sigma, one sample's worth."""
    T = max(T, dt)
    if not math.isfinite(T):
        return sigma * math.sqrt(2 * tau / dt)
    r = tau / T
    return sigma * math.sqrt(2 * r * (1 - r * (1 - math.exp(-1 / r))) * T / dt)


@njit(cache=True)
def lateral_velocity_sigma(P, rate, components, dt, averaging):
    """The white sigma of the lateral-velocity aiding every dt for the covariance P: its
    Gauss-Markov components (rows of (sigma, tau), independent: their white equivalents'
    variances add) over the time the filter averages it over, averaging x sigma_heading /
    sigma_rate (rate: the first of the three rate-error states; nav.control.LateralAiding)."""
    e = EPS.start + 2
    rate_var = (P[rate, rate] + P[rate + 1, rate + 1] + P[rate + 2, rate + 2]) / 3
    T = averaging * math.sqrt(P[e, e] / rate_var) if rate_var > 0 else math.inf
    var = 0.0
    for k in range(components.shape[0]):
        var += gm_white_sigma(components[k, 0], components[k, 1], dt, T) ** 2
    return math.sqrt(var)


@njit(cache=True)
def lateral_velocity_second_order(v_n, C_nb, P):
    """(mean, variance) of the lateral-velocity measurement's part second order in the
    velocity and attitude errors u = (dv, eps) ~ N(0, P[VE, VE]) (VE: their adjacent
    states in P), the Gaussian second-order filter's terms for lateral_velocity.

    The true body-y velocity is y^T v with y = R(psi e_D) R(eps_t) y_hat (the nav package's
    attitude error: exp([eps x]) y_hat + (psi e_D x eps_t) x y_hat / 2 to second order),
    v = v_hat - dv, so to second order v_b_hat - v_b = (first order) + (eps x y_hat).dv
    - [(y_hat.eps)(eps.v_hat) - |eps|^2 (y_hat.v_hat)] / 2 - psi (e_D x eps_t).(y_hat x
    v_hat) / 2 = ... + u^T B u, whose mean is tr(B P) and variance 2 tr(B P B P) for a
    Gaussian u.
    """
    # compiled: it runs every epoch (numpy's small products and cross cost ~0.1 ms)
    y = np.ascontiguousarray(C_nb[:, 1])
    v = v_n
    yv = y[0] * v[0] + y[1] * v[1] + y[2] * v[2]
    B = np.zeros((6, 6))
    # (eps x y).dv = -dv^T [y x] eps: the off-diagonal blocks, half each
    Y = jit.skew(y)
    for i in range(3):
        for j in range(3):
            B[i, 3 + j] = -0.5 * Y[i, j]
            B[3 + j, i] = -0.5 * Y[i, j]
            B[3 + i, 3 + j] = -0.25 * (y[i] * v[j] + v[i] * y[j])
        B[3 + i, 3 + i] += 0.5 * yv
    # psi (e_D x eps_t).a = psi (a_E eps_N - a_N eps_E), a = y x v: symmetric, halved twice
    aN, aE = y[1] * v[2] - y[2] * v[1], y[2] * v[0] - y[0] * v[2]
    B[5, 3] = B[3, 5] = B[3, 5] - 0.25 * aE
    B[5, 4] = B[4, 5] = B[4, 5] + 0.25 * aN
    o = DV.start
    BP = np.zeros((6, 6))
    for i in range(6):
        for k in range(6):
            b = B[i, k]
            if b != 0.0:
                for j in range(6):
                    BP[i, j] += b * P[o + k, o + j]
    mean = var = 0.0
    for i in range(6):
        mean += BP[i, i]
        for j in range(6):
            var += BP[i, j] * BP[j, i]
    return mean, 2.0 * var


def zero_velocity(v_n, sigma, n):
    """Alignment: parked, v_n = 0, 3 rows."""
    H = np.zeros((3, n))
    H[:, DV] = np.eye(3)
    return np.asarray(v_n, float).copy(), H, np.eye(3) * sigma**2


def zero_rate(omega_ib_b, H_omega, C_nb, lat, sigma, n):
    """Alignment: parked, the body turns with the Earth: omega_ib_b = C_bn omega_ie_n, 3 rows
    of n error states. omega_ib_b is the INS's rate estimate, H_omega (3, k <= n) its error
    domega = H_omega x over the first k states (the GF-INS: its rate state; the gyro INS:
    -dbg, as the gyro bias observation).

    C_bn_hat = C_bn (I + [eps x]), so omega_hat - C_bn_hat w_ie = domega + C_bn [w_ie x] eps.
    """
    C_bn = C_nb.T
    w_ie = earth.omega_ie_n(lat)
    z = omega_ib_b - C_bn @ w_ie
    H = np.zeros((3, n))
    H[:, :H_omega.shape[1]] = H_omega
    H[:, EPS] = C_bn @ skew(w_ie)
    return z, H, np.eye(3) * sigma**2
