"""Per-sample errors of a run against its truth: the one definition that score, review,
montecarlo and the filter tests share.

A run (a gfbench.log.runlog.RunLog, from an MCAP file or gfbench.offline.runs) is compared
with its truth where both exist: nav states and GPS fixes are matched to truth records of
the same IMU sample k = round(t_s x imu_rate), so a truth stream that is decimated (the bus
publishes it at 10 Hz), has lost records or ends early costs only the samples it lacks.

Errors are estimated minus true (nav package conventions), SI, per channel:
  north/east/down     position error in metres (nav.earth.position_error_ned)
  vn/ve/vd            NED velocity error
  roll/pitch/heading  differences of the Euler angles (wrapped); the filter has no sigma
  eps_n/eps_e/eps_d   the filter's attitude error state eps: C_hat = (I - [eps x]) C
  omega_x/y/z         body rate error omega_hat - omega (b frame)
Sigmas are the filter's 1-sigma per state; where the log has the nav's covariance records
(nav/covariance), a track also holds each SIGMA_GROUPS block's full 3 x 3 covariance (cov),
the position's in N, E, D metres as the errors. NEES of a block is then e^T P^-1 e with
that block (nees_full, what the field calls NEES), and the diagonal one, the sum over the
block of (e_i / sigma_i)^2 (nees), is kept beside it: it ignores the correlations within a
block. Cross-covariances between blocks are not recorded. See docs/scoring.md.
"""
import math
from dataclasses import dataclass

import numpy as np

from nav import earth
from nav.rotation import attitude_error, euler_from_quat, mat_from_quat, wrap_angle
from nav.states import covariance_matrices


class ScoreError(ValueError):
    """A run log that cannot be scored; the message names the file and what is missing."""


_UNITS = {'m': ('m', 1.0), 'mps': ('m/s', 1.0), 'deg': ('deg', 180.0 / math.pi),
          'radps': ('rad/s', 1.0)}


@dataclass(frozen=True)
class Channel:
    key: str        # report / JSON key; its suffix is the report unit (SI inside, deg at the edge)
    group: str      # position | velocity | euler | attitude | omega
    label: str

    @property
    def unit(self):
        return _UNITS[self.key.rpartition('_')[2]][0]

    @property
    def scale(self):
        """Factor from the SI value to the report unit."""
        return _UNITS[self.key.rpartition('_')[2]][1]


NAV_CHANNELS = (
    Channel('north_m', 'position', 'north'), Channel('east_m', 'position', 'east'),
    Channel('down_m', 'position', 'down'),
    Channel('vn_mps', 'velocity', 'v north'), Channel('ve_mps', 'velocity', 'v east'),
    Channel('vd_mps', 'velocity', 'v down'),
    Channel('roll_deg', 'euler', 'roll'), Channel('pitch_deg', 'euler', 'pitch'),
    Channel('heading_deg', 'euler', 'heading'),
    Channel('eps_n_deg', 'attitude', 'eps north (tilt)'),
    Channel('eps_e_deg', 'attitude', 'eps east (tilt)'),
    Channel('eps_d_deg', 'attitude', 'eps down (heading)'),
    Channel('omega_x_radps', 'omega', 'omega x'), Channel('omega_y_radps', 'omega', 'omega y'),
    Channel('omega_z_radps', 'omega', 'omega z'),
)
GPS_CHANNELS = NAV_CHANNELS[:6]
# the blocks of the filter state whose 1-sigma the nav record carries (NEES blocks), in the
# order of the covariance record's blocks (nav.states.COVARIANCE_BLOCKS)
SIGMA_GROUPS = ('position', 'velocity', 'attitude', 'omega')


@dataclass(frozen=True)
class Track:
    """Errors (n, channels) against truth with their 1-sigma (NaN where there is none), and
    cov (n, 4, 3, 3), the covariance of each SIGMA_GROUPS block's channels, or None where
    the run recorded none."""
    t_s: np.ndarray
    error: np.ndarray
    sigma: np.ndarray
    channels: tuple
    cov: np.ndarray | None = None

    def index(self, key):
        return [c.key for c in self.channels].index(key)

    def column(self, key):
        i = self.index(key)
        return self.error[:, i], self.sigma[:, i]

    def columns(self, group):
        return [i for i, c in enumerate(self.channels) if c.group == group]

    def where(self, mask):
        return Track(self.t_s[mask], self.error[mask], self.sigma[mask], self.channels,
                     None if self.cov is None else self.cov[mask])

    def nees(self, groups):
        """Diagonal NEES over the channels of the given groups, per sample."""
        cols = [i for g in groups for i in self.columns(g)]
        return np.sum((self.error[:, cols] / self.sigma[:, cols]) ** 2, axis=1)

    def nees_full(self, group):
        """NEES e^T P^-1 e of a SIGMA_GROUPS block with its full 3 x 3 covariance, per sample
        (None without cov)."""
        if self.cov is None:
            return None
        return quadratic_form_inverse(self.cov[:, SIGMA_GROUPS.index(group)],
                                      self.error[:, self.columns(group)])


def quadratic_form_inverse(P, e):
    """e^T P^-1 e per sample of symmetric P (n, 3, 3) and e (n, 3), by the adjugate: a
    singular or non-finite P gives inf or NaN there, never an exception for the batch."""
    a, b, c, d, f, g = (P[:, i, j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    # the cofactors of the symmetric P = [[a, b, c], [b, d, f], [c, f, g]]
    A, B, C = d * g - f * f, c * f - b * g, b * f - c * d
    D, E, F = a * g - c * c, b * c - a * f, a * d - b * b
    x, y, z = e[:, 0], e[:, 1], e[:, 2]
    q = A * x * x + D * y * y + F * z * z + 2 * (B * x * y + C * x * z + E * y * z)
    with np.errstate(divide='ignore', invalid='ignore'):
        return q / (a * A + b * B + c * C)


@dataclass(frozen=True)
class NavTrack:
    track: Track
    on_ground: np.ndarray       # truth's weight-on-wheels at each sample
    aligning: np.ndarray        # the filter's parked-alignment flag
    unmatched: int              # nav states without a truth record (not scored)


@dataclass(frozen=True)
class Residuals:
    """GPS innovations z - H x in NED (m, m/s; down = -height), with sqrt(diag S) and the
    receiver's sigma in the same axes."""
    t_s: np.ndarray
    nu: np.ndarray              # (n, 6)
    sigma_filter: np.ndarray    # (n, 6)
    sigma_gps: np.ndarray       # (n, 6), NaN where the fix itself is not in the log
    nis: np.ndarray
    accepted: np.ndarray


def imu_rate_hz(log):
    rate = log.meta.get('imu_rate_hz') if isinstance(log.meta, dict) else None
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0:
        raise ScoreError(f"{log.path}: the run's start document has no usable imu_rate_hz "
                         f"(got {rate!r}); expected the IMU rate in Hz")
    return float(rate)


def _sample_keys(t_s, rate):
    return np.round(np.asarray(t_s, float) * rate).astype(np.int64)


def match(t_s, ref_t_s, rate):
    """(index into ref, found) for each time: same IMU sample, whatever the order of ref."""
    keys, first = np.unique(_sample_keys(ref_t_s, rate), return_index=True)
    if len(keys) == 0:
        return np.zeros(len(t_s), int), np.zeros(len(t_s), bool)
    k = _sample_keys(t_s, rate)
    pos = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
    return first[pos], keys[pos] == k


def _metres(lat, lon, h, d_lat, d_lon, d_h):
    """(lat, lon, h) offsets -> NED metres at (lat, lon, h), exactly as errors are scaled."""
    return earth.position_error_ned(lat + d_lat, lon + d_lon, h + d_h, lat, lon, h)


def nav_track(log):
    """The nav solution of a run against its truth, at every nav state that has truth."""
    if len(log.truth) == 0 or len(log.states) == 0:
        raise ScoreError(f"{log.path}: nothing to score: {len(log.truth)} truth records, "
                         f"{len(log.states)} nav states")
    S = log.states
    i, found = match(S['t_s'], log.truth['t_s'], imu_rate_hz(log))
    S, T = S[found], log.truth[i[found]]
    cov = None if log.covariances is None else _covariances(S['t_s'], log.covariances,
                                                            imu_rate_hz(log))
    e_r = earth.position_error_ned(S['lat_rad'], S['lon_rad'], S['h_m'],
                                   T['lat_rad'], T['lon_rad'], T['h_m'])
    s_r = np.abs(_metres(S['lat_rad'], S['lon_rad'], S['h_m'], *S['sigma_r'].T))
    q_hat, q = S['q_nb'], T['q_nb']
    eps = attitude_error(mat_from_quat(q_hat), mat_from_quat(q))
    euler = wrap_angle(np.stack(euler_from_quat(q_hat), -1) - np.stack(euler_from_quat(q), -1))
    no_sigma = np.full((len(S), 3), np.nan)
    error = np.hstack([e_r, S['v_n'] - T['v_n'], euler, eps, S['omega_ib_b'] - T['omega_ib_b']])
    sigma = np.hstack([s_r, S['sigma_v'], no_sigma, S['sigma_eps'], S['sigma_omega']])
    return NavTrack(Track(S['t_s'], error, sigma, NAV_CHANNELS, cov), T['on_ground'].copy(),
                    S['aligning'].copy(), int((~found).sum()))


def _covariances(t_s, records, rate):
    """(n, 4, 3, 3) blocks of the covariance records of the nav states at times t_s (those
    of the same IMU sample; NaN for a state without one)."""
    j, found = match(t_s, records['t_s'], rate)
    out = np.full((len(t_s), len(SIGMA_GROUPS), 3, 3), np.nan)
    out[found] = covariance_matrices(records[j[found]])
    return out


def gps_track(log):
    """The GPS fixes alone against truth (the paper's comparison), with the receiver sigmas."""
    G = log.gps
    i, found = match(G['t_s'], log.truth['t_s'], imu_rate_hz(log))
    G, T = G[found], log.truth[i[found]]
    e_r = earth.position_error_ned(G['lat_rad'], G['lon_rad'], G['h_m'],
                                   T['lat_rad'], T['lon_rad'], T['h_m'])
    s_r = np.abs(_metres(G['lat_rad'], G['lon_rad'], G['h_m'], G['sigma_lat_rad'],
                         G['sigma_lon_rad'], G['sigma_h_m']))
    s_v = np.repeat(G['sigma_v_mps'][:, None], 3, axis=1)
    return Track(G['t_s'], np.hstack([e_r, G['v_n'] - T['v_n']]), np.hstack([s_r, s_v]),
                 GPS_CHANNELS)


def residuals(log):
    """The GPS innovations of the run, converted to NED at the nav position of their time."""
    inn, S = log.innovations, log.states
    t = inn['t_s']
    lat, lon, h = (np.interp(t, S['t_s'], S[k]) for k in ('lat_rad', 'lon_rad', 'h_m'))

    def to_ned(d):
        return np.hstack([_metres(lat, lon, h, d[:, 0], d[:, 1], d[:, 2]), d[:, 3:]])
    sd = np.sqrt(np.diagonal(inn['S'], axis1=1, axis2=2))
    sg = np.full((len(t), 6), np.nan)
    if len(log.gps):
        G = log.gps
        j, found = match(t, G['t_s'], imu_rate_hz(log))
        sg[found] = np.column_stack([G[k][j[found]] for k in ('sigma_lat_rad', 'sigma_lon_rad',
                                                              'sigma_h_m', 'sigma_v_mps',
                                                              'sigma_v_mps', 'sigma_v_mps')])
    return Residuals(t, to_ned(inn['nu']), np.abs(to_ned(sd)), np.abs(to_ned(sg)),
                     inn['nis'].copy(), inn['accepted'].copy())
