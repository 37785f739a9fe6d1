"""Strapdown mechanisations in the local-level NED frame: the gyro-free IMU's (Strapdown)
and the conventional IMU's (GyroStrapdown), one navigation update for both (_nav_step).

Each IMU sample is a row of outputs averaged over its sample interval dt; samples are
integrated in blocks between filter epochs. Per sample each mechanisation forms the body
rotation vector theta over the interval and the interval's mean specific force f_b, and
_nav_step does the rest (velocity, position, attitude: eq. (5)-(7)), the same equations
and arithmetic for both INSs.

GF-INS: the sample is the array's m accelerometer outputs A. The rate omega_ib_b is a
state, integrated from the angular acceleration (eq. (1)); specific force comes from eq.
(2) with the centripetal term at the interval's mid-rate. Per sample:
  omega_dot  = P_w (A - b) + K_w m(omega_mid)             eq. (1), (21)-(23)
  omega_1    = omega_0 + omega_dot dt                     exact for an interval average
  theta      = omega_mid dt + (omega_0 x omega_1) dt^2 / 12   (coning term of a linear rate)
  f_b        = P_f (A - b) + K_f m(omega_mid)             eq. (2)
Gyro INS: the sample is [omega_ib_b, f_b] (nav.gyro_imu), interval averages; with the
biases b removed, omega_k = omega_tilde_k - bg, f_b = f_tilde_k - ba, and
  theta      = omega_k dt + (omega_(k-1) x omega_k) dt^2 / 12
the two-sample ("one plus previous") coning correction (Savage 1998; Titterton & Weston
2004, ch. 11), which for a rate linear over the two intervals is the GF-INS's term.
Both, _nav_step:
  dv_n       = (I - [omega_in dt x]/2) C_nb_0 (f_b + theta x f_b / 2) dt
               + (g_n - (2 omega_ie + omega_en) x v_n) dt eq. (6)
  q_nb_1     = q(-omega_in_n dt) * q_nb_0 * q(theta)      eq. (7)
  position   trapezoidal in velocity                      eq. (5)
The block loops are compiled with numba: per-sample Python on 3-vectors costs ~20 us, which
alone would cap the filter below its 30,000 steps/s goal; compiled it is ~0.3 us.
"""
import math

import numpy as np
from numba import njit

from . import earth, jit
from .accel_array import monomials
from .gyro_imu import ACCEL, GYRO
from .rotation import mat_from_quat
from .states import DB, DB_ROW, DBG, DR, DV, DW, EPS, NavState

# layout of the compiled kernel's state vector
LAT, LON, HGT = 0, 1, 2
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
RATE = slice(10, 13)
X_SIZE = RATE.stop          # the rate comes last (the gyro INS: its last sample's)


class _Solution:
    """The INS solution (the state vector x of the kernels) and the bias estimates b."""

    def __init__(self, state: NavState):
        self.x = np.zeros(X_SIZE)
        self.set_state(state)

    def set_state(self, s: NavState):
        self.t = float(s.t_s)
        self.x[LAT], self.x[LON], self.x[HGT] = s.lat, s.lon, s.h
        self.x[VEL] = s.v_n
        self.x[QUAT] = np.asarray(s.q_nb, float) / np.linalg.norm(s.q_nb)
        self.x[RATE] = s.omega_ib_b
        self.b = np.array(s.b, dtype=float)

    lat = property(lambda self: self.x[LAT])
    lon = property(lambda self: self.x[LON])
    h = property(lambda self: self.x[HGT])
    v_n = property(lambda self: self.x[VEL].copy())
    q_nb = property(lambda self: self.x[QUAT].copy())
    omega_ib_b = property(lambda self: self.x[RATE].copy())

    @property
    def C_nb(self):
        return mat_from_quat(self.x[QUAT])

    def accelerate(self, a_n, dt):
        """Add a_n dt (a_n in m/s^2, n) to the velocity: what the filter's model adds to
        the block."""
        x, v = self.x, VEL.start
        # element by element: on 3-vectors numpy's slicing costs more than the sums
        x[v] += a_n[0] * dt
        x[v + 1] += a_n[1] * dt
        x[v + 2] += a_n[2] * dt


class Strapdown(_Solution):
    """The GF-INS: integrates blocks of the array's outputs."""

    def __init__(self, array, state: NavState):
        self._P_f = np.ascontiguousarray(array.P_f)
        self._P_w = np.ascontiguousarray(array.P_w)
        self._K_f = np.ascontiguousarray(array.K_f)
        self._K_w = np.ascontiguousarray(array.K_w)
        # the cube's omega_dot has no centripetal leak; other arrays may
        self._quad_w = bool(np.abs(array.K_w).max() > 1e-12 * np.abs(array.P_w).max())
        super().__init__(state)

    def correct(self, x):
        """Remove the estimated errors x (nav.states' GF-INS layout, estimated minus true)
        from the solution.

        C_nb_hat = (I - [eps x]) C_nb, so the corrected attitude is exp([eps x]) C_nb_hat:
        an n-side rotation by eps, q_nb <- q(eps) * q_nb_hat.
        """
        _correct(self.x, self.b, x[DR], x[DV], x[EPS], x[DW], x[DB])

    def run(self, A, dt):
        """Integrate a block of samples A (n, m) taken every dt (s).

        Returns the mean of f_n over the block (for the error model's F). The bias
        estimate is constant over a block: it only changes at filter updates.
        """
        A = np.ascontiguousarray(A, dtype=float)
        f_n = _integrate(self.x, self.b, A, self._P_f, self._P_w, self._K_f, self._K_w,
                         self._quad_w, dt)
        self.t += dt * len(A)
        return f_n

    def specific_force_b(self, A_mean):
        """A block's mean body specific force, bias-compensated (eq. (2)), from its mean
        outputs A_mean at the rate the block ends on: the side force the fixed-wing aiding
        reads (nav.control.LateralAiding). In the body frame from the outputs themselves,
        not f_n turned back by one attitude (in a roll the block's turn puts p dt/2 |f|
        into its y axis: 0.05 m/s^2 at 0.1 rad/s)."""
        return self._P_f @ (A_mean - self.b) + self._K_f @ monomials(self.x[RATE])


class GyroStrapdown(_Solution):
    """The gyro INS: integrates blocks of the conventional IMU's sample rows. Its x[RATE]
    is the last sample's bias-compensated rate (the next sample's coning term; at the start,
    the state's rate); omega_mean the last block's mean bias-compensated rate."""

    def __init__(self, state: NavState):
        super().__init__(state)
        self.omega_mean = self.x[RATE].copy()

    def correct(self, x):
        """Remove the estimated errors x (nav.states' gyro INS layout) from the solution:
        the navigation part as the GF-INS's; the biases b <- b - db, and the compensated
        rates with them: omega_hat = omega_tilde - bg_hat grows by dbg."""
        _correct_gyro(self.x, self.b, self.omega_mean, x[DR], x[DV], x[EPS], x[DB_ROW],
                      x[DBG])

    def run(self, A, dt):
        """Integrate a block of sample rows A (n, 6) taken every dt (s); the mean of f_n
        over the block."""
        A = np.ascontiguousarray(A, dtype=float)
        self.omega_mean = A[:, GYRO].mean(0) - self.b[GYRO]
        f_n = _integrate_gyro(self.x, self.b, A, dt)
        self.t += dt * len(A)
        return f_n

    def specific_force_b(self, A_mean):
        """A block's mean body specific force, bias-compensated, from its mean sample row
        A_mean (as the GF-INS's)."""
        return A_mean[ACCEL] - self.b[ACCEL]


@njit(cache=True)
def _correct_nav(x, dr, dv, eps):
    """The navigation part of a correction, in place on the kernels' state vector x: the
    attitude error as the nav package defines it (the tilt, then the heading about D),
    q_nb <- q(eps_D e_D) * q(eps_N, eps_E, 0) * q_nb, normalised."""
    x[POS] -= dr
    x[VEL] -= dv
    q = x[QUAT]
    pw, px, py, pz = jit.quat_from_rotvec_components(eps[0], eps[1], 0.0)
    q[0], q[1], q[2], q[3] = jit.quat_mul_components(pw, px, py, pz, q[0], q[1], q[2], q[3])
    # q(eps_D e_D) * q: its components written out (a rotation about the third axis)
    c, s = math.cos(0.5 * eps[2]), math.sin(0.5 * eps[2])
    q[0], q[1], q[2], q[3] = (c * q[0] - s * q[3], c * q[1] - s * q[2], c * q[2] + s * q[1],
                              c * q[3] + s * q[0])
    q /= math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


@njit(cache=True)
def _correct(x, b, dr, dv, eps, domega, db):
    # compiled: it runs every epoch, and on 3-vectors numpy's per-call overhead is its cost
    _correct_nav(x, dr, dv, eps)
    x[RATE] -= domega
    b -= db


@njit(cache=True)
def _correct_gyro(x, b, omega_mean, dr, dv, eps, db, dbg):
    _correct_nav(x, dr, dv, eps)
    x[RATE] += dbg
    omega_mean += dbg
    b -= db


@njit(cache=True)
def _mono(wx, wy, wz, K, i):
    """Row i of K @ m(omega), m = [wx^2, wy^2, wz^2, wy wz, wz wx, wx wy]."""
    return (K[i, 0] * wx * wx + K[i, 1] * wy * wy + K[i, 2] * wz * wz
            + K[i, 3] * wy * wz + K[i, 4] * wz * wx + K[i, 5] * wx * wy)


@njit(cache=True)
def _integrate(x, b, A, P_f, P_w, K_f, K_w, quad_w, dt):
    lat, lon, h = x[POS]
    vn, ve, vd = x[VEL]
    qw, qx, qy, qz = x[QUAT]
    w0x, w0y, w0z = x[RATE]
    m = A.shape[1]
    sfn = sfe = sfd = 0.0
    # gravity to first order in height over the block (a block climbs < 2 m)
    g0 = jit.gravity_down(lat, h)
    dg_dh = jit.dgravity_down(lat, h)[1]
    h0 = h
    for k in range(A.shape[0]):
        # eq. (1), (21)-(23): angular acceleration from the bias-compensated outputs
        ax = ay = az = 0.0
        fx = fy = fz = 0.0
        for j in range(m):
            a = A[k, j] - b[j]
            ax += P_w[0, j] * a
            ay += P_w[1, j] * a
            az += P_w[2, j] * a
            fx += P_f[0, j] * a
            fy += P_f[1, j] * a
            fz += P_f[2, j] * a
        if quad_w:
            # general arrays: the centripetal leak into omega_dot, at the mid-rate, which
            # omega_dot moves: fixed-point passes from the leak-free one, each ~|K_w| |w| dt
            # (~1e-3) closer; one left a 1e-6..5e-5 rad/s rate drift on ideal sensors, three
            # reach round-off (tests/bench/test_sensors.py, the closure of every layout)
            px, py, pz = ax, ay, az
            for _ in range(3):
                mx, my, mz = w0x + 0.5 * ax * dt, w0y + 0.5 * ay * dt, w0z + 0.5 * az * dt
                ax = px + _mono(mx, my, mz, K_w, 0)
                ay = py + _mono(mx, my, mz, K_w, 1)
                az = pz + _mono(mx, my, mz, K_w, 2)
        w1x, w1y, w1z = w0x + ax * dt, w0y + ay * dt, w0z + az * dt
        mx, my, mz = 0.5 * (w0x + w1x), 0.5 * (w0y + w1y), 0.5 * (w0z + w1z)
        # eq. (2): specific force with the centripetal term at the mid-rate
        fx += _mono(mx, my, mz, K_f, 0)
        fy += _mono(mx, my, mz, K_f, 1)
        fz += _mono(mx, my, mz, K_f, 2)
        # body rotation vector over the interval: the mean rate, the coning of a linear one
        tx, ty, tz = _rotation_vector(mx, my, mz, w0x, w0y, w0z, w1x, w1y, w1z, dt)
        lat, lon, h, vn, ve, vd, qw, qx, qy, qz, dvn, dve, dvd = _nav_step(
            lat, lon, h, vn, ve, vd, qw, qx, qy, qz, tx, ty, tz, fx, fy, fz, g0, dg_dh, h0, dt)
        sfn += dvn
        sfe += dve
        sfd += dvd
        w0x, w0y, w0z = w1x, w1y, w1z
    return _store(x, lat, lon, h, vn, ve, vd, qw, qx, qy, qz, w0x, w0y, w0z,
                  (sfn, sfe, sfd), A.shape[0] * dt)


@njit(cache=True)
def _integrate_gyro(x, b, A, dt):
    lat, lon, h = x[POS]
    vn, ve, vd = x[VEL]
    qw, qx, qy, qz = x[QUAT]
    w0x, w0y, w0z = x[RATE]
    g, a = GYRO.start, ACCEL.start
    sfn = sfe = sfd = 0.0
    g0 = jit.gravity_down(lat, h)
    dg_dh = jit.dgravity_down(lat, h)[1]
    h0 = h
    for k in range(A.shape[0]):
        # the bias-compensated interval averages
        w1x, w1y, w1z = A[k, g] - b[g], A[k, g + 1] - b[g + 1], A[k, g + 2] - b[g + 2]
        fx, fy, fz = A[k, a] - b[a], A[k, a + 1] - b[a + 1], A[k, a + 2] - b[a + 2]
        # theta = alpha_k + alpha_(k-1) x alpha_k / 12, alpha = omega dt: the same coning
        # term, of the interval averages of two intervals
        tx, ty, tz = _rotation_vector(w1x, w1y, w1z, w0x, w0y, w0z, w1x, w1y, w1z, dt)
        lat, lon, h, vn, ve, vd, qw, qx, qy, qz, dvn, dve, dvd = _nav_step(
            lat, lon, h, vn, ve, vd, qw, qx, qy, qz, tx, ty, tz, fx, fy, fz, g0, dg_dh, h0, dt)
        sfn += dvn
        sfe += dve
        sfd += dvd
        w0x, w0y, w0z = w1x, w1y, w1z
    return _store(x, lat, lon, h, vn, ve, vd, qw, qx, qy, qz, w0x, w0y, w0z,
                  (sfn, sfe, sfd), A.shape[0] * dt)


@njit(cache=True, inline='always')
def _rotation_vector(mx, my, mz, w0x, w0y, w0z, w1x, w1y, w1z, dt):
    """Body rotation vector over an interval of mean rate m: m dt + dt^2 / 12 (w0 x w1),
    the coning term of a rate linear from w0 to w1."""
    c = dt * dt / 12.0
    return (mx * dt + c * (w0y * w1z - w0z * w1y), my * dt + c * (w0z * w1x - w0x * w1z),
            mz * dt + c * (w0x * w1y - w0y * w1x))


@njit(cache=True)
def _store(x, lat, lon, h, vn, ve, vd, qw, qx, qy, qz, wx, wy, wz, dv_sum, block_s):
    """The block's end state into x; the block's mean specific force in n (its summed
    velocity increments over its length)."""
    x[POS] = lat, lon, h
    x[VEL] = vn, ve, vd
    x[QUAT] = qw, qx, qy, qz
    x[RATE] = wx, wy, wz
    return np.array(dv_sum) / block_s


@njit(cache=True)
def _nav_step(lat, lon, h, vn, ve, vd, qw, qx, qy, qz, tx, ty, tz, fx, fy, fz, g0, dg_dh, h0,
              dt):
    """One sample of eq. (5)-(7) from the interval's body rotation vector theta = (tx, ty,
    tz) and mean specific force f_b = (fx, fy, fz); gravity g0 + dg_dh (h - h0), to first
    order in height over the block. The new (lat, lon, h, v_n, q_nb) and the sample's
    velocity increment from the specific force in n (the block's mean f_n sums them)."""
    # velocity increment in the start-of-interval body frame: (f + theta x f / 2) dt
    gx = (fx + 0.5 * (ty * fz - tz * fy)) * dt
    gy = (fy + 0.5 * (tz * fx - tx * fz)) * dt
    gz = (fz + 0.5 * (tx * fy - ty * fx)) * dt

    # radii and rates written out, not jit.radii and earth.omega_*_n: one sin and cos
    # serve them all, and jit.radii's order of operations rounds differently
    slat, clat = math.sin(lat), math.cos(lat)
    wgt = 1.0 - earth.E2 * slat * slat
    R_N = earth.A / math.sqrt(wgt)                  # eq. (12)
    R_M = R_N * (1.0 - earth.E2) / wgt              # eq. (13)
    rn, rm = R_N + h, R_M + h
    wie_n, wie_d = earth.OMEGA_E * clat, -earth.OMEGA_E * slat
    wen_n, wen_e, wen_d = ve / rn, -vn / rm, -ve * slat / clat / rn
    # C_nb at the interval start times the body increment
    dvn = ((1 - 2 * (qy * qy + qz * qz)) * gx + 2 * (qx * qy - qw * qz) * gy
           + 2 * (qx * qz + qw * qy) * gz)
    dve = (2 * (qx * qy + qw * qz) * gx + (1 - 2 * (qx * qx + qz * qz)) * gy
           + 2 * (qy * qz - qw * qx) * gz)
    dvd = (2 * (qx * qz - qw * qy) * gx + 2 * (qy * qz + qw * qx) * gy
           + (1 - 2 * (qx * qx + qy * qy)) * gz)
    # the n frame turns by omega_in dt meanwhile: take the increment at mid-interval
    an, ae, ad = 0.5 * (wie_n + wen_n) * dt, 0.5 * wen_e * dt, 0.5 * (wie_d + wen_d) * dt
    dvn, dve, dvd = (dvn - (ae * dvd - ad * dve), dve - (ad * dvn - an * dvd),
                     dvd - (an * dve - ae * dvn))
    # eq. (6): Coriolis and transport terms -(2 omega_ie + omega_en) x v, and gravity
    ox, oy, oz = 2 * wie_n + wen_n, wen_e, 2 * wie_d + wen_d
    vn1 = vn + dvn - (oy * vd - oz * ve) * dt
    ve1 = ve + dve - (oz * vn - ox * vd) * dt
    vd1 = vd + dvd - (ox * ve - oy * vn) * dt + (g0 + dg_dh * (h - h0)) * dt
    # eq. (5): position, trapezoidal in velocity
    lat = lat + 0.5 * (vn + vn1) / rm * dt
    lon = lon + 0.5 * (ve + ve1) / (rn * clat) * dt
    h = h - 0.5 * (vd + vd1) * dt
    # eq. (7): q_nb <- q(-omega_in dt) q_nb q(theta)
    pw, px, py, pz = jit.quat_from_rotvec_components(tx, ty, tz)
    qw, qx, qy, qz = jit.quat_mul_components(qw, qx, qy, qz, pw, px, py, pz)
    # the n frame turns < 1e-5 rad a step: its quaternion to first order (error < 1e-16)
    qw, qx, qy, qz = (qw + an * qx + ae * qy + ad * qz,
                      qx - an * qw - ae * qz + ad * qy,
                      qy + an * qz - ae * qw - ad * qx,
                      qz - an * qy + ae * qx - ad * qw)
    nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (lat, lon, h, vn1, ve1, vd1, qw * nq, qx * nq, qy * nq, qz * nq, dvn, dve, dvd)
