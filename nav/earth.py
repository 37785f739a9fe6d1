"""WGS-84 Earth model: radii of curvature, normal gravity, Earth and transport rates.

Plain Python (the compiled kernels use nav.jit's compiled copies of radii and gravity)."""
import math

import numpy as np

from .rotation import wrap_angle

A = 6378137.0                   # semi-major axis a (m)
F_FLAT = 1 / 298.257223563      # flattening f
E2 = F_FLAT * (2 - F_FLAT)      # first eccentricity squared e^2
B = A * (1 - F_FLAT)            # semi-minor axis (m)
OMEGA_E = 7.292115e-5           # Earth rotation rate omega_e (rad/s)
GM = 3.986004418e14             # gravitational constant (m^3/s^2)
GAMMA_E = 9.7803253359          # normal gravity at the equator (m/s^2)
K_SOMIGLIANA = 0.00193185265241
M_GRAV = OMEGA_E**2 * A**2 * B / GM


def radii(lat):
    """(R_N, R_M): transverse and meridian radii of curvature (m), eq. (12)-(13)."""
    s2 = math.sin(lat) ** 2
    w = 1.0 - E2 * s2
    # eq. (12)
    R_N = A / math.sqrt(w)
    # eq. (13)
    R_M = A * (1.0 - E2) / (w * math.sqrt(w))
    return R_N, R_M


def gravity_down(lat, h):
    """Normal gravity magnitude (m/s^2) along n-frame down: Somigliana + height terms."""
    s2 = math.sin(lat) ** 2
    g0 = GAMMA_E * (1 + K_SOMIGLIANA * s2) / math.sqrt(1 - E2 * s2)
    return g0 * (1 - 2 / A * (1 + F_FLAT + M_GRAV - 2 * F_FLAT * s2) * h + 3 / A**2 * h * h)


def dgravity_down(lat, h):
    """(d g / d lat, d g / d h) of gravity_down, for the error model's F_vr."""
    s = math.sin(lat)
    c = math.cos(lat)
    s2 = s * s
    w = 1 - E2 * s2
    g0 = GAMMA_E * (1 + K_SOMIGLIANA * s2) / math.sqrt(w)
    dg0 = GAMMA_E * 2 * s * c * (K_SOMIGLIANA / math.sqrt(w)
                                 + (1 + K_SOMIGLIANA * s2) * E2 / w**1.5 / 2)
    k = 1 - 2 / A * (1 + F_FLAT + M_GRAV - 2 * F_FLAT * s2) * h + 3 / A**2 * h * h
    dk_dlat = 2 / A * 4 * F_FLAT * s * c * h
    dk_dh = -2 / A * (1 + F_FLAT + M_GRAV - 2 * F_FLAT * s2) + 6 / A**2 * h
    return dg0 * k + g0 * dk_dlat, g0 * dk_dh


def omega_ie_n(lat):
    """Earth rate in n (rad/s)."""
    return np.array([OMEGA_E * math.cos(lat), 0.0, -OMEGA_E * math.sin(lat)])


def omega_en_n(lat, h, v_n):
    """Transport rate of n with respect to e, in n (rad/s)."""
    R_N, R_M = radii(lat)
    return np.array([v_n[1] / (R_N + h), -v_n[0] / (R_M + h),
                     -v_n[1] * math.tan(lat) / (R_N + h)])


def ecef_from_lla(lat, lon, h):
    """ECEF position (m), arrays broadcast; last axis of the result is xyz."""
    lat, lon, h = np.asarray(lat), np.asarray(lon), np.asarray(h)
    R_N = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return np.stack([(R_N + h) * np.cos(lat) * np.cos(lon),
                     (R_N + h) * np.cos(lat) * np.sin(lon),
                     (R_N * (1 - E2) + h) * np.sin(lat)], -1)


def lla_from_ecef(r_e):
    """(lat, lon, h) from ECEF (..., 3), iterated to sub-micrometre."""
    r_e = np.asarray(r_e, dtype=float)
    x, y, z = r_e[..., 0], r_e[..., 1], r_e[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1 - E2))
    for _ in range(6):
        R_N = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - R_N
        lat = np.arctan2(z, p * (1 - E2 * R_N / (R_N + h)))
    R_N = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - R_N
    return lat, lon, h


def mat_en(lat, lon):
    """C_en: takes n-frame (NED) vectors to ECEF; arrays broadcast to (..., 3, 3)."""
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    return np.stack([
        np.stack([-sl * co, -so, -cl * co], -1),
        np.stack([-sl * so, co, -cl * so], -1),
        np.stack([cl, np.zeros_like(cl), -sl], -1),
    ], -2)


def ned_offset(lat_ref, lon_ref, h_ref, lat, lon, h):
    """NED displacement (m) of (lat, lon, h) from the reference point (exact, via ECEF)."""
    d_e = ecef_from_lla(lat, lon, h) - ecef_from_lla(lat_ref, lon_ref, h_ref)
    return np.einsum('...ji,...j->...i', mat_en(lat_ref, lon_ref), d_e)


def position_error_ned(lat_hat, lon_hat, h_hat, lat, lon, h):
    """(lat, lon, h) error expressed in metres North, East, Down (estimated - true)."""
    lat = np.asarray(lat, dtype=float)
    R_N = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    R_M = R_N * (1 - E2) / (1 - E2 * np.sin(lat) ** 2)
    return np.stack([(np.asarray(lat_hat) - lat) * (R_M + h),
                     wrap_angle(np.asarray(lon_hat) - lon) * (R_N + h) * np.cos(lat),
                     -(np.asarray(h_hat) - h)], -1)

