"""Strapdown mechanisation of the gyro-free IMU in the local-level NED frame.

Each IMU sample is the array's m accelerometer outputs A averaged over its sample
interval dt; samples are integrated in blocks between filter epochs. The rate omega_ib_b is a state, integrated from the
angular acceleration (eq. (1)); specific force comes from eq. (2) with the centripetal term
evaluated at the interval's mid-rate; attitude, velocity and position follow eq. (5)-(7).

Integration scheme (consistent with interval-average outputs):
  omega_dot  = P_w (A - b) + K_w m(omega)                 eq. (1), (21)-(23)
  omega_1    = omega_0 + omega_dot dt                     exact for an interval average
  theta      = (omega_0 + omega_1)/2 dt + (omega_0 x omega_1) dt^2 / 12   (coning term)
  f_b        = P_f (A - b) + K_f m(omega_mid)             eq. (2)
  dv_n       = (I - [omega_in dt x]/2) C_nb_0 (f_b + theta x f_b / 2) dt
               + (g_n - (2 omega_ie + omega_en) x v_n) dt
  q_nb_1     = q(-omega_in_n dt) * q_nb_0 * q(theta)      eq. (7)
  position   trapezoidal in (lat, lon, h)                 eq. (5)
The per-sample recursion uses plain floats: numpy's per-call cost on 3-vectors is ~50x
the arithmetic; what does not depend on the previous sample is done per block in numpy.
"""
import math
from dataclasses import dataclass

import numpy as np

from . import earth
from .accel_array import monomials
from .rotation import cross, mat_from_quat, quat_from_rotvec


@dataclass
class NavState:
    """The INS solution; the nav conventions apply (SI, geodetic, NED, q_nb)."""
    t_s: float
    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    q_nb: np.ndarray
    omega_ib_b: np.ndarray
    b: np.ndarray            # estimated accelerometer biases (m/s^2), one per sensor


class Strapdown:
    """Integrates IMU samples into a NavState (kept as floats for speed)."""

    def __init__(self, array, state: NavState):
        self.array = array
        self._quad_w = bool(np.any(array.K_w != 0.0))
        self.set_state(state)

    # -- state exchange ----------------------------------------------------------------
    def set_state(self, s: NavState):
        self.t = float(s.t_s)
        self.lat, self.lon, self.h = float(s.lat), float(s.lon), float(s.h)
        self.vn, self.ve, self.vd = (float(x) for x in s.v_n)
        q = np.asarray(s.q_nb, dtype=float)
        self.q = list(q / np.linalg.norm(q))
        self.w = [float(x) for x in s.omega_ib_b]
        self.b = [float(x) for x in s.b]
        self.f_b = [0.0, 0.0, 0.0]
        self.omega_dot = [0.0, 0.0, 0.0]

    def state(self) -> NavState:
        return NavState(self.t, self.lat, self.lon, self.h, np.array([self.vn, self.ve, self.vd]),
                        np.array(self.q), np.array(self.w), np.array(self.b))

    @property
    def C_nb(self):
        return mat_from_quat(self.q)

    @property
    def v_n(self):
        return np.array([self.vn, self.ve, self.vd])

    # -- integration -------------------------------------------------------------------
    def run(self, A, dt):
        """Integrate a block of interval-average samples A (n, m) taken every dt (s).

        The bias estimate is constant over a block (it only changes at filter updates),
        so the linear algebra of eq. (1)-(2) is done for the whole block at once; the
        attitude, velocity and position recursions then run per sample on floats.
        Returns the mean of f_n over the block (for the error model's F).
        """
        arr = self.array
        Ac = np.asarray(A, dtype=float) - np.asarray(self.b)
        w0 = np.asarray(self.w)
        # eq. (1), (21)-(23): angular acceleration, then the rate by exact summation
        omega_dot = Ac @ arr.P_w.T
        omega_end = w0 + np.cumsum(omega_dot, 0) * dt
        if self._quad_w:
            # general arrays: centripetal leak into omega_dot at the mid-rate, one pass
            omega_start = np.vstack([w0, omega_end[:-1]])
            omega_dot = omega_dot + monomials(0.5 * (omega_start + omega_end)) @ arr.K_w.T
            omega_end = w0 + np.cumsum(omega_dot, 0) * dt
        omega_start = np.vstack([w0, omega_end[:-1]])
        mid = 0.5 * (omega_start + omega_end)
        # eq. (2): specific force with the centripetal term at the mid-rate
        f_b = Ac @ arr.P_f.T + monomials(mid) @ arr.K_f.T
        # body rotation vector over each interval, with the coning term of a linear rate
        theta = mid * dt + cross(omega_start, omega_end) * (dt * dt / 12.0)
        # velocity increment in the start-of-interval body frame: f + theta x f / 2
        g_b = (f_b + 0.5 * cross(theta, f_b)) * dt
        q_theta = quat_from_rotvec(theta)
        f_n_sum = self._recurse(g_b.tolist(), q_theta.tolist(), dt)
        self.w = omega_end[-1].tolist()
        self.f_b = f_b[-1].tolist()
        self.omega_dot = omega_dot[-1].tolist()
        return np.array(f_n_sum) / len(g_b)

    def _recurse(self, g_b, q_theta, dt):
        """Attitude, velocity, position per sample: eq. (5)-(7) on plain floats."""
        lat, lon, h = self.lat, self.lon, self.h
        vn, ve, vd = self.vn, self.ve, self.vd
        qw, qx, qy, qz = self.q
        sfn = sfe = sfd = 0.0
        # gravity to first order in height over the block (the block climbs < 2 m)
        g0 = earth.gravity_down(lat, h)
        dg_dh = earth.dgravity_down(lat, h)[1]
        h0 = h
        for (gx, gy, gz), (pw, px, py, pz) in zip(g_b, q_theta):
            slat, clat = math.sin(lat), math.cos(lat)
            wgt = 1.0 - earth.E2 * slat * slat
            R_N = earth.A / math.sqrt(wgt)                  # eq. (12)
            R_M = R_N * (1.0 - earth.E2) / wgt              # eq. (13)
            rn, rm = R_N + h, R_M + h
            tlat = slat / clat
            wie_n, wie_d = earth.OMEGA_E * clat, -earth.OMEGA_E * slat
            wen_n, wen_e, wen_d = ve / rn, -vn / rm, -ve * tlat / rn
            # C_nb at the interval start times the body velocity increment
            dvn = (1 - 2 * (qy * qy + qz * qz)) * gx + 2 * (qx * qy - qw * qz) * gy + 2 * (qx * qz + qw * qy) * gz
            dve = 2 * (qx * qy + qw * qz) * gx + (1 - 2 * (qx * qx + qz * qz)) * gy + 2 * (qy * qz - qw * qx) * gz
            dvd = 2 * (qx * qz - qw * qy) * gx + 2 * (qy * qz + qw * qx) * gy + (1 - 2 * (qx * qx + qy * qy)) * gz
            # the n frame turns by omega_in dt meanwhile: take the increment at mid-interval
            an, ae, ad = 0.5 * (wie_n + wen_n) * dt, 0.5 * wen_e * dt, 0.5 * (wie_d + wen_d) * dt
            dvn, dve, dvd = dvn - (ae * dvd - ad * dve), dve - (ad * dvn - an * dvd), dvd - (an * dve - ae * dvn)
            sfn += dvn
            sfe += dve
            sfd += dvd
            # eq. (6): Coriolis and transport terms -(2 omega_ie + omega_en) x v, gravity
            ox, oy, oz = 2 * wie_n + wen_n, wen_e, 2 * wie_d + wen_d
            vn1 = vn + dvn - (oy * vd - oz * ve) * dt
            ve1 = ve + dve - (oz * vn - ox * vd) * dt
            vd1 = vd + dvd - (ox * ve - oy * vn) * dt + (g0 + dg_dh * (h - h0)) * dt
            # eq. (5): position, trapezoidal in velocity
            lat = lat + 0.5 * (vn + vn1) / rm * dt
            lon = lon + 0.5 * (ve + ve1) / (rn * clat) * dt
            h = h - 0.5 * (vd + vd1) * dt
            vn, ve, vd = vn1, ve1, vd1
            # eq. (7): q_nb <- q(-omega_in dt) q_nb q(theta); the n-frame turns < 1e-5 rad
            # a step, so its rotation quaternion is taken to first order (error < 1e-16)
            qw, qx, qy, qz = (qw * pw - qx * px - qy * py - qz * pz,
                              qw * px + qx * pw + qy * pz - qz * py,
                              qw * py - qx * pz + qy * pw + qz * px,
                              qw * pz + qx * py - qy * px + qz * pw)
            qw, qx, qy, qz = (qw + an * qx + ae * qy + ad * qz,
                              qx - an * qw - ae * qz + ad * qy,
                              qy + an * qz - ae * qw - ad * qx,
                              qz - an * qy + ae * qx - ad * qw)
            k = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw * k, qx * k, qy * k, qz * k
        self.lat, self.lon, self.h = lat, lon, h
        self.vn, self.ve, self.vd = vn, ve, vd
        self.q = [qw, qx, qy, qz]
        self.t += dt * len(g_b)
        return sfn / dt, sfe / dt, sfd / dt


