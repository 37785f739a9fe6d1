"""Starting the filter from a stream of IMU samples and GPS fixes, then feeding it.

The same code runs offline (tests, Monte Carlo) and inside the nav process, so a run gives
bit-identical output either way. Stream order contract: a GPS fix whose t_avail_s <= t_k is
delivered before IMU sample k (the bench publishes in that order). IMU samples come in runs
of any length (on_imu), so a fix goes between runs; how the samples are cut into runs does
not change the result.
The IMU picks the INS (ins_model): an accelerometer array (nav.accel_array) runs the GF-INS,
a GyroImu (nav.gyro_imu) the gyro reference INS (cfg.gyro its gyro grade); either starts,
aligns and is fed the same way, from the same stream order.
"""
from dataclasses import replace

import numpy as np

from .accel_array import cube
from .config import HISTORY_EPOCHS, load_config, whole_ratio
from .earth import gravity_down
from .filter import AidedIns, GfModel, ground_start, specific_force_outputs
from .gyro_imu import GyroImu
from .gyro_ins import GyroModel
from .sensor_spec import gyro_grade
from .states import INNOVATION_DTYPE, AirStart, NavState, covariance, nav_sigmas


def ins_model(cfg, imu, imu_rate_hz):
    """The model (nav.filter's contract) of the INS that reads `imu`: the gyro INS's for a
    GyroImu, the GF-INS's for an accelerometer array."""
    if isinstance(imu, GyroImu):
        return GyroModel(cfg, imu_rate_hz)
    return GfModel(cfg, imu)


class NavRunner:
    def __init__(self, cfg, imu, imu_rate_hz, start):
        self.cfg, self.imu, self.imu_rate_hz, self.start = cfg, imu, imu_rate_hz, start
        self.model = ins_model(cfg, imu, imu_rate_hz)
        self.filter = None
        self._first_fix = None
        self._held = []             # runs (t_s, A) of samples held until the filter can start
        self._t0 = None

    @property
    def array(self):
        """The IMU (the bus's nav checks each sample's width against its size)."""
        return self.imu

    def on_gps(self, fix):
        # the fix a start is made from initialises the position: using it again (it
        # arrives after the start when it has latency) would count it twice
        if isinstance(self.start, AirStart) and fix['t_s'] <= self.start.state.t_s + 1e-9:
            return
        if self.filter is not None:
            self.filter.add_gps(fix)
        elif self._first_fix is None:
            self._first_fix = fix
            self._t0 = float(fix['t_s'])

    def on_imu(self, t_s, A):
        """Consecutive IMU samples: times t_s (k,), outputs A (k, m)."""
        if self.filter is None:
            A = self._start(np.asarray(t_s, float), A)
        if self.filter is not None and len(A):
            self.filter.add_imu(A)

    def _start(self, t_s, A):
        """Start the filter if these samples let it; returns the samples it has still to
        integrate (none while it has not started)."""
        if isinstance(self.start, AirStart):
            # samples up to the handed-over state are history
            later = t_s > self.start.state.t_s + 1e-9
            if not later.any():
                return A[:0]
            self.filter = AidedIns(self.model, self.start.state, self.start.P0,
                                   self.imu_rate_hz, align=False)
            return A[int(np.argmax(later)):]
        # a ground start begins at its first fix, which arrives its latency later: the
        # samples from the fix's time on are held until then (a start at the arrival would
        # put every later time tag off by the latency); what is older than the filter's
        # history of epochs can precede no fix the filter could take
        self._held.append((t_s, A))
        if self._first_fix is None:
            horizon = t_s[-1] - HISTORY_EPOCHS * self.cfg.epoch_s
            self._held = [(t, a) for t, a in self._held if t[-1] > horizon]
            return A[:0]
        t_s = np.concatenate([t for t, _ in self._held])
        A = np.concatenate([a for _, a in self._held])
        later = t_s > self._t0 + 1e-9
        t_s, A = t_s[later], A[later]
        n_block = whole_ratio(self.cfg.epoch_s, 1 / self.imu_rate_hz)   # the filter's epoch
        if len(A) < n_block:
            self._held = [(t_s, A)]
            return A[:0]
        self._held = []
        state, P0 = ground_start(self.model, self._t0, self._first_fix, A[:n_block],
                                 self.start.heading_rad)
        self.filter = AidedIns(self.model, state, P0, self.imu_rate_hz)
        return A

    def results(self):
        """(states, innovations, summary); (None, None, ...) until the filter has started."""
        f = self.filter
        if f is None:
            return None, None, {"started": False}
        return (f.states.copy(),
                np.array(f.innovations, dtype=INNOVATION_DTYPE),
                {"started": True, **f.summary()})


def warm_up(cfg=None, imu=None, imu_rate_hz=100.0, epochs=3):
    """Run a throwaway filter over a few epochs of a parked, level IMU and one GPS update,
    so that what is loaded or compiled on first use (numba's cached kernels, numpy's
    dispatch) is ready before a run's first sample. Any configuration and IMU of the INS
    do (the kernels are compiled per argument type, not size): by default nav/defaults.toml's
    and the paper's cube, the GF-INS; a GyroImu warms the gyro INS (cfg must name a gyro
    grade). On a fresh checkout this compiles the kernels into their cache (~20 s, once per
    version of nav/'s sources: `make` does it at install)."""
    cfg = load_config() if cfg is None else cfg
    imu = cube(0.1) if imu is None else imu
    model = ins_model(cfg, imu, imu_rate_hz)
    lat, h = 0.7, 100.0
    g = gravity_down(lat, h)
    state = NavState(0.0, lat, 0.0, h, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                     np.zeros(imu.size))
    P0 = covariance(model.n, (*nav_sigmas([1e-6, 1e-6, 10.0], 0.1, 1e-3, 1e-2),
                              *model.start_sigmas))
    f = AidedIns(model, state, P0, imu_rate_hz, align=False)
    A = specific_force_outputs(imu, np.array([0.0, 0.0, -g]))
    n = epochs * whole_ratio(cfg.epoch_s, 1 / imu_rate_hz)
    fix = {'t_s': n / imu_rate_hz, 't_avail_s': n / imu_rate_hz, 'lat_rad': lat, 'lon_rad': 0.0,
           'h_m': h, 'v_n': np.zeros(3), 'sigma_lat_rad': 1e-6, 'sigma_lon_rad': 1e-6,
           'sigma_h_m': 10.0, 'sigma_v_mps': 0.1}
    f.add_imu(np.tile(A, (n, 1)))
    f.add_gps(fix)
    f.add_imu(np.tile(A, (n, 1)))


def warm_up_ins(ins, gyro_grade_name='consumer'):
    """warm_up of one INS of nav.states.INS_KINDS: the GF-INS's kernels, or the gyro INS's
    (with any gyro grade: the kernels do not depend on it)."""
    if ins == 'gyro':
        warm_up(replace(load_config(), gyro=gyro_grade(gyro_grade_name)), GyroImu())
    else:
        warm_up()

