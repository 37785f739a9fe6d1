"""Measurement models. Each returns (z, H, R) for the error state of nav.errormodel.

z is always (INS-computed quantity) - (measured quantity), so that z = H x + v with x the
estimated-minus-true error state (eq. (29)). They serve both INSs: what they measure
depends on the navigation error (DR, DV, EPS, the same slices in both layouts), and the
zero-rate measurement takes the INS's rate estimate with its own Jacobian H_omega.
"""
import numpy as np
from numba import njit

from . import earth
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


def lateral_velocity_second_order(v_n, C_nb, P_ve):
    """(mean, variance) of the lateral-velocity measurement's part second order in the
    velocity and attitude errors u = (dv, eps) ~ N(0, P_ve) (P_ve: their 6 x 6 block), the
    Gaussian second-order filter's terms for lateral_velocity.

    The true body-y velocity is y^T v with y = exp([eps x]) y_hat, v = v_hat - dv, so to
    second order v_b_hat - v_b = (first order) + (eps x y_hat).dv
    - [(y_hat.eps)(eps.v_hat) - |eps|^2 (y_hat.v_hat)] / 2 = ... + u^T B u, whose mean is
    tr(B P) and variance 2 tr(B P B P) for a Gaussian u.
    """
    y = C_nb[:, 1]
    v = np.asarray(v_n, float)
    B = np.zeros((6, 6))
    # (eps x y).dv = -dv^T [y x] eps: the off-diagonal blocks, half each
    B[:3, 3:] = -0.5 * skew(y)
    B[3:, :3] = B[:3, 3:].T
    B[3:, 3:] = -0.25 * (np.outer(y, v) + np.outer(v, y)) + 0.5 * (y @ v) * np.eye(3)
    BP = B @ P_ve
    return float(np.trace(BP)), float(2.0 * np.sum(BP * BP.T))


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
