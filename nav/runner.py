"""Starting the filter from a stream of IMU samples and GPS fixes, then feeding it.

The same code runs offline (tests, Monte Carlo) and inside the nav process, so a run gives
bit-identical output either way. Stream order contract: a GPS fix whose t_avail_s <= t_k is
delivered before IMU sample k (the bench publishes in that order).
"""
from dataclasses import dataclass

import numpy as np

from .earth import gravity_down
from .filter import INNOVATION_DTYPE, GfIns, ground_start, initial_covariance, nav_dtype
from .mechanisation import NavState


@dataclass(frozen=True)
class GroundStart:
    """Power-up parked: align for cfg.alignment_s; heading as configured (rad)."""
    heading_rad: float


@dataclass(frozen=True)
class AirStart:
    """Initial state and covariance handed over by the host (a documented IC path)."""
    state: NavState
    P0: np.ndarray


class NavRunner:
    def __init__(self, cfg, array, imu_rate_hz, start):
        self.cfg, self.array, self.imu_rate_hz, self.start = cfg, array, imu_rate_hz, start
        self.filter = None
        self._first_fix = None
        self._pending = []          # samples held until the filter can start
        self._t0 = None

    def on_gps(self, fix):
        if self.filter is not None:
            self.filter.add_gps(fix)
        elif self._first_fix is None:
            # the first fix initialises the position; using it again would count it twice
            self._first_fix = fix
            self._t0 = float(fix['t_s'])

    def on_imu(self, t_s, A):
        if self.filter is not None:
            self.filter.add_imu(A)
            return
        if isinstance(self.start, AirStart):
            if t_s <= self.start.state.t_s + 1e-9:
                return              # samples before the handed-over state are history
            self.filter = GfIns(self.cfg, self.array, self.start.state, self.start.P0,
                                self.imu_rate_hz, align=False)
            self.filter.add_imu(A)
            return
        if self._first_fix is None or t_s <= self._t0 + 1e-9:
            return                  # nothing to start from yet: the INS is not running
        self._pending.append(A)
        n_block = int(round(self.cfg.epoch_s * self.imu_rate_hz))
        if len(self._pending) == n_block:
            state, P0 = ground_start(self.cfg, self.array, self._t0, self._first_fix,
                                     self._pending, self.start.heading_rad, self.imu_rate_hz)
            self.filter = GfIns(self.cfg, self.array, state, P0, self.imu_rate_hz)
            for a in self._pending:
                self.filter.add_imu(a)
            self._pending.clear()

    def results(self):
        """(states, innovations, summary); (None, None, ...) until the filter has started."""
        f = self.filter
        if f is None:
            return None, None, {"started": False}
        return (np.array(f.states, dtype=nav_dtype(self.array.size)),
                np.array(f.innovations, dtype=INNOVATION_DTYPE),
                {"started": True, **f.summary()})


def warm_up(cfg, array, imu_rate_hz, epochs=3):
    """Run a throwaway filter over a few epochs of a parked, level IMU and one GPS update,
    so that what is loaded or compiled on first use (numba's cached kernels, numpy's
    dispatch) is ready before a real-time run's first sample is due."""
    lat, h = 0.7, 100.0
    g = gravity_down(lat, h)
    state = NavState(0.0, lat, 0.0, h, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                     np.zeros(array.size))
    P0 = initial_covariance(array, [1e-6, 1e-6, 10.0], 0.1, 1e-3, 1e-2, 1e-4, 1e-3)
    f = GfIns(cfg, array, state, P0, imu_rate_hz, align=False)
    A = array.measure(np.array([0.0, 0.0, -g]), np.zeros(3), np.zeros(3))
    n = int(round(epochs * cfg.epoch_s * imu_rate_hz))
    fix = {'t_s': n / imu_rate_hz, 't_avail_s': n / imu_rate_hz, 'lat_rad': lat, 'lon_rad': 0.0,
           'h_m': h, 'v_n': np.zeros(3), 'sigma_lat_rad': 1e-6, 'sigma_lon_rad': 1e-6,
           'sigma_h_m': 10.0, 'sigma_v_mps': 0.1}
    for k in range(2 * n):
        if k == n:
            f.add_gps(fix)
        f.add_imu(A)
