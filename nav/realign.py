"""In-flight re-alignment from GPS, for when the filter has lost the attitude.

A gyro-free INS cannot bridge long GPS outages: the angular random walk of omega
(integrated angular acceleration noise) leaves the attitude tens of degrees off after
~30 s. When GPS comes back and the attitude is lost (nav.control.AttitudeCheck, or the gate
rejects its fixes), the attitude is rebuilt from two vector pairs (TRIAD):
  - the specific force: measured in b by the array (mean over the fixes' interval, with
    the biases the re-alignment keeps), known in n from the GPS acceleration:
    f_n = dv_n/dt - g_n (+ Coriolis, < 0.01 m/s^2);
  - the body y axis: in coordinated flight (no sideslip, no lateral specific force) both
    the velocity and the specific force lie in the body x-z plane, so y_b is along v x f,
    known in n from the GPS velocity. This holds climbing or descending, banked or not;
    the course alone fixes the body x axis only when the velocity is horizontal.
The two pairs fix C_nb uniquely, with the body x axis forward (v_b_x > 0) when f_b is
right. A wrong f_b (biases the outage corrupted, once: a confident 180 deg heading) can
give a body x axis pointing backwards, so the result is checked (check) before it is
taken: an airborne fixed wing's body x axis lies within max_track_angle_deg of its
velocity over ground, and the measured specific force has the size of the GPS one.
"""
import math

import numpy as np

from . import earth

Y_B = np.array([0.0, 1.0, 0.0])


def triad(f_b, f_n, v_n):
    """C_nb from the specific force pair and the velocity in n (coordinated flight)."""
    # level flight: v = +x_b, f = -z_b g, so v x f = +y_b g: y_n is +y_b in n
    y_n = np.cross(v_n, f_n)
    t1_b = f_b / np.linalg.norm(f_b)
    t1_n = f_n / np.linalg.norm(f_n)
    t2_b = np.cross(t1_b, Y_B)
    t2_n = np.cross(t1_n, y_n)
    t2_b /= np.linalg.norm(t2_b)
    t2_n /= np.linalg.norm(t2_n)
    B = np.column_stack([t1_b, t2_b, np.cross(t1_b, t2_b)])
    N = np.column_stack([t1_n, t2_n, np.cross(t1_n, t2_n)])
    return N @ B.T


def track_angle(C_nb, v_n):
    """The angle (rad) between the body x axis and the velocity v_n: angle of attack,
    sideslip and crab for a fixed wing flying forward, ~pi for a reversed heading."""
    speed = np.linalg.norm(v_n)
    if speed == 0:
        return 0.0
    return math.acos(max(-1.0, min(1.0, float(C_nb[:, 0] @ v_n) / speed)))


def check(C_nb, f_b, f_n, v_n, max_track_angle_rad, specific_force_tolerance_mps2):
    """None if a re-aligned C_nb is that of a fixed wing flying forward with the measured
    specific force f_b the GPS one f_n, else why not."""
    angle = track_angle(C_nb, v_n)
    if angle > max_track_angle_rad:
        return f"its body x axis would be {math.degrees(angle):.0f} deg off the ground track"
    gap = abs(np.linalg.norm(f_b) - np.linalg.norm(f_n))
    if gap > specific_force_tolerance_mps2:
        return (f"the measured specific force ({np.linalg.norm(f_b):.2f} m/s^2) and the GPS "
                f"one ({np.linalg.norm(f_n):.2f} m/s^2) disagree")
    return None


def from_gps(f_b, fix0, fix1):
    """(C_nb, omega_nb_n, f_n) from the mean body specific force f_b over [fix0, fix1] and
    the fixes (f_n: the GPS specific force TRIAD paired with f_b)."""
    dt = float(fix1['t_s'] - fix0['t_s'])
    v0, v1 = np.asarray(fix0['v_n'], float), np.asarray(fix1['v_n'], float)
    lat, h = float(fix1['lat_rad']), float(fix1['h_m'])
    # the interval's mean velocity, paired with its mean specific force
    v = 0.5 * (v0 + v1)
    w_ie, w_en = earth.omega_ie_n(lat), earth.omega_en_n(lat, h, v)
    # eq. (6) solved for f_n over the interval
    f_n = (v1 - v0) / dt + np.cross(2 * w_ie + w_en, v) - [0.0, 0.0, earth.gravity_down(lat, h)]
    C_nb = triad(np.asarray(f_b, float), f_n, v)
    turned = math.remainder(math.atan2(v1[1], v1[0]) - math.atan2(v0[1], v0[0]), 2 * math.pi)
    return C_nb, np.array([0.0, 0.0, turned / dt]), f_n
