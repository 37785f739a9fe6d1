"""What describes a navigation solution and how a run starts, as plain data: the error
states' layouts, the solution and innovation records, the start conditions, P0.

Both INSs' error states begin with the same navigation error NAV = [dr, dv, eps] (DR, DV,
EPS); the GF-INS's goes on with its rate and its accelerometers' lumped biases (DW, DB),
the gyro INS's with its gyro and accelerometer biases (DBG, DBA). Either one's biases are
one per output of its IMU's sample row, in that row's order.

No numba here (nor in anything this imports): the bench, the recorder and the tools
describe runs with these and need not load the compiler (~0.2 s a process); the filter's
compiled kernels live in errormodel, kalman, measurements, mechanisation and output, with
what they share in nav.jit.
"""
from dataclasses import dataclass

import numpy as np

# the GF-INS's error state x (eq. (8)): position (lat, lon, h), velocity, attitude, rate,
# biases
DR = slice(0, 3)
DV = slice(3, 6)
EPS = slice(6, 9)
NAV = slice(0, 9)         # dr, dv, eps: the navigation error, the same in both INSs
DW = slice(9, 12)
DB = slice(12, None)      # one lumped bias per accelerometer: 6 for the cube -> 18 states

# the gyro INS's error state (15): the navigation error, then the biases of its sample row
DBG = slice(9, 12)        # gyro biases (rad/s)
DBA = slice(12, 15)       # accelerometer biases (m/s^2)
DB_ROW = slice(9, 15)     # both, in its sample-row order (nav.gyro_imu)
GYRO_INS_STATES = 15

# the INSs a run can fly: the GF-INS on the run's accelerometer array, the gyro reference
# INS on the reference IMU (bench.sensors.GyroImuModel); the first of a run's is its main one
INS_KINDS = ('gf', 'gyro')


def n_states(n_sensors):
    return 12 + n_sensors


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
    b: np.ndarray            # estimated biases, one per IMU output (the GF-INS: per
                             # accelerometer, m/s^2; the gyro INS: gyros rad/s, then accels)


@dataclass(frozen=True)
class GroundStart:
    """Power-up parked: align for cfg.alignment_s; heading as configured (rad)."""
    heading_rad: float


@dataclass(frozen=True)
class AirStart:
    """Initial state and covariance handed over by the host (a documented IC path)."""
    state: NavState
    P0: np.ndarray


def nav_dtype(n_sensors):
    """Nav state record: the solution, its 1-sigma per state, and the filter's flags; one
    bias per IMU output (the gyro INS's: its 3 gyros', then its 3 accelerometers'), and its
    rate estimate with that estimate's 1-sigma (the GF-INS: the rate state)."""
    m = n_sensors
    return np.dtype([
        ('t_s', 'f8'), ('lat_rad', 'f8'), ('lon_rad', 'f8'), ('h_m', 'f8'), ('v_n', 'f8', (3,)),
        ('q_nb', 'f8', (4,)), ('omega_ib_b', 'f8', (3,)), ('bias', 'f8', (m,)),
        ('sigma_r', 'f8', (3,)),       # lat (rad), lon (rad), h (m)
        ('sigma_v', 'f8', (3,)), ('sigma_eps', 'f8', (3,)), ('sigma_omega', 'f8', (3,)),
        ('sigma_bias', 'f8', (m,)), ('aligning', '?'),
    ])


# The covariance record (nav.output), one per nav_dtype record: the upper triangles (row by
# row: 11 12 13 22 23 33) of P's 3 x 3 blocks of the record's four 1-sigma'd states, with
# those fields' meanings: position in N, E, D metres (m^2; the error state's dlat, dlon, dh
# scaled at the record's position as nav.earth.position_error_ned scales errors), velocity
# NED (m/s)^2, attitude eps (rad^2), rate (rad/s)^2 (the same quantity as sigma_omega).
# Cross-covariances between blocks are not recorded.
COVARIANCE_BLOCKS = ('cov_r_ned', 'cov_v', 'cov_eps', 'cov_omega')
COVARIANCE_DTYPE = np.dtype([('t_s', 'f8'), *((name, 'f8', (6,)) for name in COVARIANCE_BLOCKS)])
UPPER3 = np.triu_indices(3)             # the order of a block's 6 numbers


def covariance_matrices(records):
    """(n, 4, 3, 3) symmetric blocks, in COVARIANCE_BLOCKS order, of COVARIANCE_DTYPE records."""
    out = np.empty((len(records), len(COVARIANCE_BLOCKS), 3, 3))
    for k, name in enumerate(COVARIANCE_BLOCKS):
        out[:, k, UPPER3[0], UPPER3[1]] = records[name]
        out[:, k, UPPER3[1], UPPER3[0]] = records[name]
    return out


INNOVATION_DTYPE = np.dtype([
    ('t_s', 'f8'),                  # fix time of validity
    ('nu', 'f8', (6,)),             # z - H x: lat (rad), lon (rad), h (m), vN, vE, vD (m/s)
    ('S', 'f8', (6, 6)),            # innovation covariance
    ('nis', 'f8'), ('accepted', '?'),
])


def nav_sigmas(sigma_r, sigma_v, sigma_tilt, sigma_heading):
    """(slice, 1-sigma) pairs of the navigation error; attitude as tilt (N, E) and heading
    (D) in n."""
    return ((DR, sigma_r), (DV, sigma_v), (EPS, [sigma_tilt, sigma_tilt, sigma_heading]))


def covariance(n, sigmas):
    """Diagonal P (n, n) from (slice, 1-sigma) pairs (states not named: 0)."""
    sig = np.zeros(n)
    for states, sigma in sigmas:
        sig[states] = sigma
    return np.diag(sig**2)


def initial_covariance(array, sigma_r, sigma_v, sigma_tilt, sigma_heading, sigma_rate, sigma_bias):
    """The GF-INS's diagonal P0 from 1-sigma values."""
    return covariance(n_states(array.size),
                      (*nav_sigmas(sigma_r, sigma_v, sigma_tilt, sigma_heading),
                       (DW, sigma_rate), (DB, sigma_bias)))
