"""In-flight re-alignment from GPS, for when the filter has lost the attitude.

A gyro-free INS cannot bridge long GPS outages: the angular random walk of omega
(integrated angular acceleration noise) leaves the attitude tens of degrees off after
~30 s. When GPS comes back and its fixes are rejected by the gate, the attitude is rebuilt
from two vector pairs (TRIAD):
  - the specific force: measured in b by the array (mean over the last second), known in
    n from the GPS acceleration: f_n = dv_n/dt - g_n (+ Coriolis, < 0.01 m/s^2);
  - the ground track: in coordinated flight the body x axis lies in the vertical plane of
    the GPS course (sideslip < 1 deg), which fixes the rotation about f.
"""
import math

import numpy as np

from . import earth


def triad(f_b, f_n, course_rad):
    """C_nb from the specific force pair and the course (the x-axis's vertical plane)."""
    t1_b = f_b / np.linalg.norm(f_b)
    t1_n = f_n / np.linalg.norm(f_n)
    x_b = np.array([1.0, 0.0, 0.0])
    u_n = np.array([math.cos(course_rad), math.sin(course_rad), 0.0])
    t2_b = np.cross(t1_b, x_b)
    t2_n = np.cross(t1_n, u_n)
    t2_b /= np.linalg.norm(t2_b)
    t2_n /= np.linalg.norm(t2_n)
    B = np.column_stack([t1_b, t2_b, np.cross(t1_b, t2_b)])
    N = np.column_stack([t1_n, t2_n, np.cross(t1_n, t2_n)])
    return N @ B.T


def from_gps(f_b, fix0, fix1):
    """(C_nb, omega_nb_n) from the mean body specific force over [fix0, fix1] and the fixes."""
    dt = float(fix1['t_s'] - fix0['t_s'])
    v0, v1 = np.asarray(fix0['v_n'], float), np.asarray(fix1['v_n'], float)
    lat, h = float(fix1['lat_rad']), float(fix1['h_m'])
    v = 0.5 * (v0 + v1)
    w_ie, w_en = earth.omega_ie_n(lat), earth.omega_en_n(lat, h, v)
    # eq. (6) solved for f_n over the interval
    f_n = (v1 - v0) / dt + np.cross(2 * w_ie + w_en, v) - [0.0, 0.0, earth.gravity_down(lat, h)]
    course0 = math.atan2(v0[1], v0[0])
    turned = math.remainder(math.atan2(v1[1], v1[0]) - course0, 2 * math.pi)
    C_nb = triad(np.asarray(f_b, float), f_n, course0 + 0.5 * turned)
    return C_nb, np.array([0.0, 0.0, turned / dt])
