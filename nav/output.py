"""The filter's output: nav_dtype records (nav.states) of its solution and 1-sigma values,
and beside each its COVARIANCE_DTYPE record (the 3 x 3 blocks of P of the same states), one
at the start and then one every `every` epochs, held in arrays grown by doubling.

Either INS writes the same records: its kernel state vector x (nav.mechanisation's layout:
position, velocity, q_nb, rate), its biases b, the variances of the record's 1-sigma
fields in the GF-INS's error-state order (dr, dv, eps, rate, biases), which `variances`
forms from the INS's covariance P (the GF-INS: P's diagonal), and P's blocks of dr, dv,
eps and of the states `rate` (the GF-INS's rate state, the gyro INS's gyro biases), to
whose diagonal the rate record adds `rate_variance` (the gyro INS's last sample's white
noise: what its record_variances adds); the position block is written in N, E, D metres.
"""
import math

import numpy as np
from numba import njit

from . import jit
from .mechanisation import HGT, LAT, LON, QUAT, RATE, VEL
from .states import COVARIANCE_DTYPE, DB, DR, DV, DW, EPS, nav_dtype

# a covariance record as the kernel writes it: a row of doubles (t_s, then the blocks'
# upper triangles in COVARIANCE_BLOCKS order), viewed as COVARIANCE_DTYPE (packed doubles)
_ROW = COVARIANCE_DTYPE.itemsize // 8
_NAV_STARTS = (DR.start, DV.start, EPS.start)  # the first states of dr, dv, eps


class StateLog:
    def __init__(self, n_sensors, every, variances, rate, rate_variance):
        self.every, self.variances = every, variances
        self.rate, self.rate_variance = rate.start, float(rate_variance)
        self._records = np.zeros(1024, nav_dtype(n_sensors))
        self._covariances = np.zeros((1024, _ROW))
        self._n = 0
        self._epochs = 0

    @property
    def records(self):
        """The records output so far (a view: copy to keep)."""
        return self._records[:self._n]

    @property
    def covariances(self):
        """The covariance records output so far, one per record (a view: copy to keep)."""
        return self._covariances[:self._n].view(COVARIANCE_DTYPE)[:, 0]

    def write(self, ins, P, aligning):
        """A record of the INS ins, its covariance P and the alignment flag."""
        if self._n == len(self._records):
            self._records = np.concatenate([self._records, np.zeros_like(self._records)])
            self._covariances = np.concatenate([self._covariances,
                                                np.zeros_like(self._covariances)])
        _write_state(self._records, self._n, ins.t, ins.x, ins.b, self.variances(P), aligning)
        _write_covariance(self._covariances[self._n], ins.t, ins.x, P, self.rate,
                          self.rate_variance)
        self._n += 1

    def end_epoch(self, ins, P, aligning):
        """An epoch is over: write its record if it is an output epoch."""
        self._epochs += 1
        if self._epochs % self.every == 0:
            self.write(ins, P, aligning)


@njit(cache=True)
def _write_state(states, i, t, x, b, variances, aligning):
    """states[i] (nav_dtype) from the INS state x, its biases b and the variances."""
    # compiled: a structured record's 14 fields cost numpy more than the filter's algebra
    out = states[i]
    sig = np.sqrt(variances)
    out['t_s'] = t
    out['lat_rad'], out['lon_rad'], out['h_m'] = x[LAT], x[LON], x[HGT]
    out['v_n'][:] = x[VEL]
    out['q_nb'][:] = x[QUAT]
    out['omega_ib_b'][:] = x[RATE]
    out['bias'][:] = b
    out['sigma_r'][:] = sig[DR]
    out['sigma_v'][:] = sig[DV]
    out['sigma_eps'][:] = sig[EPS]
    out['sigma_omega'][:] = sig[DW]
    out['sigma_bias'][:] = sig[DB]
    out['aligning'] = aligning


@njit(cache=True)
def _write_covariance(row, t, x, P, rate, rate_variance):
    """row (a COVARIANCE_DTYPE record's doubles): t, then the upper triangles of P's blocks
    of dr, dv, eps and of the rate states from `rate` (rate_variance added to its diagonal),
    the position's (dlat, dlon, dh) in N, E, D metres at the INS's position x, as the score
    scales errors (nav.earth.position_error_ned: north (R_M + h) dlat, east (R_N + h)
    cos(lat) dlon, down -dh)."""
    # compiled, on a row of doubles and P itself: slicing P's blocks in numpy and handing
    # a structured record to a kernel cost 8 times this
    row[0] = t
    lat, h = x[LAT], x[HGT]
    R_N, R_M = jit.radii(lat)
    scale = (R_M + h, (R_N + h) * math.cos(lat), -1.0)
    starts = (*_NAV_STARTS, rate)
    k = 1
    for b in range(4):
        s = starts[b]
        for r in range(3):
            for c in range(r, 3):
                v = P[s + r, s + c]
                if b == 0:
                    v = scale[r] * scale[c] * v
                elif b == 3 and r == c:
                    v += rate_variance
                row[k] = v
                k += 1
