"""The gyro-based reference INS: a 15-state INS/GPS EKF on a conventional IMU (nav.gyro_imu).

GyroModel is its model for nav.filter's engine (AidedIns), which runs it exactly as it runs
the GF-INS: the same epochs, control, history, GPS and pseudo-measurements, Kalman algebra,
feedback and re-alignment. What is its own:
  states     x = [dr, dv, eps, dbg, dba] (nav.states: DR, DV, EPS, DBG, DBA), the biases
             one per output of its sample row [gyros, accelerometers] (DB_ROW);
  mechanisation  nav.mechanisation.GyroStrapdown (two-sample coning, then the GF-INS's
             navigation update);
  F, G       nav.errormodel.gyro_system_matrix / gyro_noise_matrix;
  Q          each output's white noise (two-sided PSD = one-sided datasheet density^2 / 2,
             as the GF-INS's), each bias's random walk 2 sigma^2 / tau (the driving noise of
             the datasheet's Gauss-Markov instability): the accelerometers' are the
             GF-INS's, the two INSs differ by their gyros only;
  scale factors  lumped into the biases as the GF-INS's: the engine's scale-factor states,
             one per output of the sample row, at the datasheets' sigmas;
  zero rate  parked, the mean compensated gyro rate of the epoch observes -dbg (R adds
             that mean's white noise, N^2 / (2 epoch_s));
  sideslip   the lateral-velocity aiding as the GF-INS's, with its gyro biases as the
             rate error that sets the aiding's averaging time (nav.control.LateralAiding);
  record     nav_dtype(6): the rate is the last sample's compensated rate, its 1-sigma from
             the gyro-bias variance and that sample's white noise N^2 rate / 2; the
             covariance record's rate block likewise P's gyro-bias block + N^2 rate / 2 I.
"""
import math

import numpy as np

from .errormodel import gyro_noise_matrix, gyro_system_matrix, noise_psd
from .filter import AidedIns
from .gyro_imu import GyroImu
from .mechanisation import GyroStrapdown
from .states import DB, DB_ROW, DBA, DBG, DW, GYRO_INS_STATES, NAV, n_states

__all__ = ["GyroIns", "GyroModel"]


class GyroModel:
    """The gyro INS's parts for the engine (nav.filter's model contract); cfg.gyro is its
    gyro datasheet, cfg.sensor its accelerometers'."""

    def __init__(self, cfg, imu_rate_hz):
        if cfg.gyro is None:
            raise ValueError("the gyro INS needs a gyro grade: NavConfig.gyro is None")
        g, a = cfg.gyro, cfg.sensor
        self.cfg, self.imu = cfg, GyroImu()
        self.n = GYRO_INS_STATES
        self.BIAS = DB_ROW
        white = np.r_[np.full(3, g.noise_density ** 2 / 2), np.full(3, a.noise_density ** 2 / 2)]
        self.Q = noise_psd(white, np.r_[np.full(3, g.bias_walk_psd), np.full(3, a.bias_walk_psd)])
        self.scale_factor_sigma = np.r_[np.full(3, g.scale_factor), np.full(3, a.scale_factor)]
        self.RATE_ERROR = DBG             # omega_hat - omega = -dbg (+ white noise)
        self.start_sigmas = ((DBG, cfg.initial_gyro_bias_sigma_radps),
                             (DBA, cfg.initial_bias_sigma))
        self.realign_sigmas = ()            # no states besides the biases (kept)
        self._H_omega = np.zeros((3, self.n))
        self._H_omega[:, DBG] = -np.eye(3)  # omega_hat = omega_tilde - bg_hat: domega = -dbg
        self._zero_rate_sigma = math.hypot(cfg.zero_rate_sigma_radps,
                                           g.noise_density / math.sqrt(2 * cfg.epoch_s))
        self._sample_rate_var = g.noise_density ** 2 * imu_rate_hz / 2
        # the covariance record's rate block (nav.output): the rate error -dbg + wg has the
        # gyro biases' block plus the sample's white noise, as record_variances' rate
        self.RECORD_RATE, self.record_rate_variance = DBG, self._sample_rate_var

    @staticmethod
    def strapdown(state):
        return GyroStrapdown(state)

    @staticmethod
    def error_model(ins, f_n, C_nb):
        """(F, G) after the INS ins propagated a block: its mean f_n, its attitude C_nb."""
        return gyro_system_matrix(ins.lat, ins.h, ins.v_n, C_nb, f_n), gyro_noise_matrix(C_nb)

    def rate_measurement(self, ins):
        """(omega_hat, H_omega, sigma) for the parked zero-rate measurement: the epoch's
        mean compensated rate, a gyro-bias observation."""
        return ins.omega_mean, self._H_omega, self._zero_rate_sigma

    def record_variances(self, P):
        """The variances of a nav_dtype(6) record's 1-sigma fields, from the engine's P (its
        first states the model's; the record's layout is the GF-INS's error state's: DW the
        rate, DB the biases)."""
        d = np.diag(P)
        var = np.empty(n_states(self.imu.size))
        var[NAV] = d[NAV]
        var[DW] = d[DBG] + self._sample_rate_var
        var[DB] = d[DB_ROW]
        return var


class GyroIns(AidedIns):
    """The gyro INS: the engine on GyroModel(cfg, imu_rate_hz)."""

    def __init__(self, cfg, state0, P0, imu_rate_hz, align=True):
        super().__init__(GyroModel(cfg, imu_rate_hz), state0, P0, imu_rate_hz, align)
