"""The gyro-free IMU and the GPS receiver: what the truth looks like to the nav computer.

IMU: each accelerometer's ideal output is the interval average of
A_j = n_j . (f + omega_dot x r_j + omega x (omega x r_j)) over the sample interval
(the truth record carries interval-average f_b and omega_dot; the quadratic term is taken at
the interval's mid-rate, as the mechanisation does). Errors follow eq. (36):
    A_hat_j = A_j + dsr_j A_j + dbr_j + war_j
with a turn-on bias, an optional Gauss-Markov bias instability added to it, and white noise
of one-sided density N (the datasheet's: rms N sqrt(B) in a bandwidth B), whose average
over an interval dt has sigma N / sqrt(2 dt).
GPS: fixes of position and NED velocity with white errors of the receiver's sigmas,
reported at the resolution of its MAVLink interface (HIL_GPS: 1e-7 deg, 1 mm, 1 cm/s), so
that a fix means the same offline and after crossing the bus.
All draws come from the injected numpy Generator, in a fixed order, so (profile, seed)
reproduces a run.
"""
from dataclasses import dataclass

import numpy as np

from nav.accel_array import AccelArray, cube

GPS_DTYPE = np.dtype([
    ('t_s', 'f8'),              # time of validity (s)
    ('t_avail_s', 'f8'),        # time the fix reaches the nav computer (t_s + latency)
    ('lat_rad', 'f8'), ('lon_rad', 'f8'), ('h_m', 'f8'),
    ('v_n', 'f8', (3,)),        # NED velocity (m/s)
    ('sigma_lat_rad', 'f8'), ('sigma_lon_rad', 'f8'), ('sigma_h_m', 'f8'), ('sigma_v_mps', 'f8'),
])


@dataclass(frozen=True)
class GpsReceiver:
    """1-sigma receiver errors (the paper's section 4; velocity sigma from FACTS.md)."""
    sigma_lat_rad: float = 5e-6
    sigma_lon_rad: float = 5e-6
    sigma_h_m: float = 30.0
    sigma_v_mps: float = 0.1


@dataclass(frozen=True)
class ImuErrors:
    """The drawn error realisation (kept so scoring can compare bias estimates)."""
    bias: np.ndarray            # turn-on bias per sensor (m/s^2)
    scale_factor: np.ndarray    # per sensor (dimensionless)


def imu_array(imu_spec):
    """The accelerometer array of a profile's [imu] section (the paper's cube)."""
    return cube(imu_spec.half_size_m)


def ideal_outputs(array: AccelArray, truth, imu_rate_hz):
    """Interval-average outputs (N, m) of ideal sensors for truth records."""
    dt = 1.0 / imu_rate_hz
    w = truth['omega_ib_b']
    w_prev = np.vstack([w[:1] - truth['omega_dot_ib_b'][:1] * dt, w[:-1]])
    return array.measure(truth['f_b'], truth['omega_dot_ib_b'], 0.5 * (w + w_prev))


def draw_imu_errors(spec, n_sensors, rng):
    return ImuErrors(rng.normal(0.0, spec.bias_mps2, n_sensors) if spec.bias_mps2 else np.zeros(n_sensors),
                     rng.normal(0.0, spec.scale_factor, n_sensors) if spec.scale_factor else np.zeros(n_sensors))


def imu_outputs(array, truth, imu_rate_hz, spec, rng):
    """(A_hat (N, m), ImuErrors): eq. (36) applied to the ideal interval averages."""
    A = ideal_outputs(array, truth, imu_rate_hz)
    n, m = A.shape
    errors = draw_imu_errors(spec, m, rng)
    A_hat = A * (1.0 + errors.scale_factor) + errors.bias
    if spec.noise_density:
        A_hat += rng.normal(0.0, spec.noise_density * np.sqrt(imu_rate_hz / 2), (n, m))
    if spec.bias_instability_mps2:
        A_hat += gauss_markov(n, m, spec.bias_instability_mps2, spec.bias_correlation_s,
                              1.0 / imu_rate_hz, rng)
    return A_hat, errors


def gauss_markov(n, m, sigma, tau_s, dt, rng):
    """n samples of m independent stationary first-order Gauss-Markov processes."""
    phi = np.exp(-dt / tau_s)
    drive = rng.normal(0.0, sigma * np.sqrt(1 - phi * phi), (n, m))
    drive[0] = rng.normal(0.0, sigma, m)
    out = np.empty((n, m))
    acc = np.zeros(m)
    for k in range(n):
        acc = phi * acc + drive[k]
        out[k] = acc
    return out


def gps_fixes(truth, gps_spec, receiver: GpsReceiver, rng, imu_rate_hz):
    """GPS fixes at the receiver rate on IMU sample times, skipping outages."""
    step = imu_rate_hz / gps_spec.rate_hz
    if abs(step - round(step)) > 1e-9:
        raise ValueError(f"GPS rate {gps_spec.rate_hz} Hz must divide the IMU rate {imu_rate_hz} Hz")
    idx = np.arange(0, len(truth), int(round(step)))
    rec = truth[idx]
    out = np.zeros(len(rec), GPS_DTYPE)
    out['t_s'] = rec['t_s']
    out['t_avail_s'] = rec['t_s'] + gps_spec.latency_s
    noise = rng.normal(0.0, 1.0, (len(rec), 6))
    out['lat_rad'] = _deg_e7(rec['lat_rad'] + receiver.sigma_lat_rad * noise[:, 0])
    out['lon_rad'] = _deg_e7(rec['lon_rad'] + receiver.sigma_lon_rad * noise[:, 1])
    # (+ 0.0 turns a rounded -0.0 into +0.0: the integer wire encoding has no signed zero)
    out['h_m'] = np.round((rec['h_m'] + receiver.sigma_h_m * noise[:, 2]) * 1e3) / 1e3 + 0.0
    out['v_n'] = np.round((rec['v_n'] + receiver.sigma_v_mps * noise[:, 3:]) * 1e2) / 1e2 + 0.0
    out['sigma_lat_rad'] = receiver.sigma_lat_rad
    out['sigma_lon_rad'] = receiver.sigma_lon_rad
    out['sigma_h_m'] = receiver.sigma_h_m
    out['sigma_v_mps'] = receiver.sigma_v_mps
    keep = np.ones(len(out), bool)
    for start, end in gps_spec.outages_s:
        keep &= ~((out['t_s'] >= start) & (out['t_s'] < end))
    return out[keep]


def _deg_e7(rad):
    """Round an angle to the 1e-7 degree of the MAVLink integer encoding (rad in, rad out)."""
    return np.radians(np.round(np.degrees(rad) * 1e7) / 1e7) + 0.0
